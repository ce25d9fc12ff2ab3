"""Compiling C: the one place that runs a C compiler.

Used for our native FMUs (:mod:`cosim.tools.native_build`), the native controller law alone (its tests and
benchmark), third-party FMUs that ship only ``sources/`` (:mod:`cosim.fmi.binaries`) and the CSV row
formatter (:mod:`cosim.loop.row_format`). :func:`compile_binary` compiles groups of C files, each group with
its flags, in parallel and links them into one shared library or program.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, Optional, Sequence

#: Debian's cross compiler for the win64 binaries
MINGW = "x86_64-w64-mingw32-gcc"
SANITIZE_FLAGS = ("-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer", "-g")


def c_compiler() -> Optional[str]:
    """Path of the C compiler for this machine (``$CC``, else cc/gcc/clang, as fmpy's build looks), or None."""
    given = os.environ.get("CC")
    if given:
        return shutil.which(given)
    return next((p for p in map(shutil.which, ("cc", "gcc", "clang")) if p), None)


def compilers() -> Dict[str, Optional[str]]:
    """target -> its compiler on PATH (None if missing): ``linux`` :func:`c_compiler`, ``windows`` :data:`MINGW`."""
    return {"linux": c_compiler(), "windows": shutil.which(MINGW)}


def fmpy_headers() -> Path:
    """The FMI 2.0 and 3.0 headers fmpy ships (``fmpy/c-code``): what every FMU built here compiles against."""
    import fmpy

    return Path(fmpy.__file__).parent / "c-code"


@dataclass(frozen=True)
class SourceGroup:
    """C files compiled with the same flags (an FMI 3.0 buildDescription's source-file set)."""

    files: Sequence[str]  # paths relative to the sources folder, or absolute
    flags: Sequence[str]  # compiler flags (besides the target's -shared/-fPIC/-static)
    #: every header its files include: then its objects depend on these files alone and are reused across
    #: the builds of one process (the controllers share DAQP and the law); None: not reused
    headers: Optional[Sequence[str]] = None


def run_compiler(cmd: Sequence[str], cwd: Path, what: str) -> str:
    """Run one compiler command in ``cwd``; returns its warnings ("" if none). RuntimeError if it fails: a first
    line naming ``what`` with the compiler's first lines, then its whole output."""
    done = subprocess.run(list(map(str, cmd)), cwd=cwd, capture_output=True, text=True)
    if done.returncode != 0:
        output = (done.stderr or done.stdout).strip()
        raise RuntimeError(f"{what} failed ({Path(cmd[0]).name} exited {done.returncode}): "
                           f"{' '.join(output.split())[:300]}\n{output}")
    return done.stderr.strip()


#: object files of groups with declared headers, by the SHA-256 of compiler, flags, source and headers
_OBJECTS: Dict[str, bytes] = {}


def _compile(sources: Path, group: SourceGroup, c_file: str, cmd: Sequence[str], obj: Path, what: str) -> str:
    """Compile one file of ``group`` into ``obj`` (reused from :data:`_OBJECTS` if its inputs are the same)."""
    key = None
    if group.headers is not None:
        h = hashlib.sha256(repr(tuple(map(str, cmd))).encode())
        for name in (c_file, *group.headers):
            h.update(str(name).encode() + b"\0" + (sources / name).read_bytes())
        key = h.hexdigest()
        if key in _OBJECTS:
            obj.write_bytes(_OBJECTS[key])
            return ""
    warnings = run_compiler([*cmd, "-o", str(obj)], sources, what)
    if key is not None:
        _OBJECTS[key] = obj.read_bytes()
    return warnings


def compile_binary(sources: Path, groups: Sequence[SourceGroup], target: str, compiler: str, out: Path,
                   sanitize: bool = False, include_dirs: Sequence[str] = (), export_all: bool = False,
                   program: bool = False, libraries: Sequence[str] = ()) -> str:
    """Compile ``groups`` (each with its flags; the compiler runs in ``sources``) and link one shared library
    ``out`` (or, ``program``, an executable); returns the compiler's warnings ("" if none), RuntimeError with
    its output if it fails.

    ``target`` ``linux``: position-independent code, its symbols hidden unless ``export_all`` (an FMU exports
    its FMI functions by their declarations), ``sanitize`` with ASan and UBSan, linked with ``-lm``;
    ``windows`` (mingw): a static runtime, stripped, no link timestamp and a fixed image base (reproducible).
    ``include_dirs``: besides ``sources``; ``libraries``: more link arguments (``-ldl``)."""
    if target == "linux":
        code = ["-fPIC", *(() if export_all else ("-fvisibility=hidden",)), *(SANITIZE_FLAGS if sanitize else ())]
        link = [*(() if program else ("-shared",)), *(SANITIZE_FLAGS if sanitize else ())]
        libs = ["-lm", *libraries]
    else:
        code = []
        link = [*(() if program else ("-shared",)), "-static", "-static-libgcc", "-s", "-Wl,--no-insert-timestamp",
                "-Wl,--disable-auto-image-base"]
        libs = list(libraries)
    includes = [f"-I{d}" for d in (".", *include_dirs)]
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="objects-", dir=out.parent) as tmp:
        jobs = [(group, c_file, Path(tmp) / f"{i}_{j}_{Path(c_file).stem}.o")
                for i, group in enumerate(groups) for j, c_file in enumerate(group.files)]
        if not jobs:
            raise RuntimeError(f"no C file to compile into {out.name}")
        with ThreadPoolExecutor(max_workers=min(4, os.cpu_count() or 1)) as pool:
            warnings = list(pool.map(lambda job: _compile(
                sources, job[0], job[1], [compiler, *job[0].flags, *code, *includes, "-c", str(job[1])], job[2],
                f"{Path(compiler).name} ({target}) on {Path(job[1]).name}"), jobs))
        objects = [str(obj) for _, _, obj in jobs]
        warnings.append(run_compiler([compiler, *link, "-o", str(out.resolve()), *objects, *libs], sources,
                                     f"{Path(compiler).name} ({target}) linking {out.name}"))
    return "\n".join(w for w in warnings if w)
