"""Compile the native controller law (``native/rcci_law.c`` on the vendored DAQP) with a generated design.

The sources and flags in one place, for the tests, the benchmark and the FMU build:

* :data:`DAQP_SOURCES` are compiled with :data:`DAQP_FLAGS`, the floating-point flags of the ``daqp`` wheel
  (its ``setup.py``), so the native and the Python PSSC take the same DAQP iterations;
* :data:`LAW_SOURCES` with :data:`LAW_FLAGS` (C99, no FMA contraction: the law's arithmetic is numpy's
  operation by operation).

:func:`compile_objects` compiles both once into a cache folder keyed by the sources, flags and compiler; :func:`link_law` links them with a design
(:func:`fmu_controller.native_design.write_design`) into a shared library (``-shared -fPIC``) or, with
``main`` sources, into a program.  ``cc`` is the C compiler's path (the caller finds it).
"""
from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Sequence

NATIVE = Path(__file__).parent / "native"
DAQP = NATIVE / "vendor" / "daqp"
DAQP_SOURCES = tuple(sorted((DAQP / "src").glob("*.c")))
LAW_SOURCES = (NATIVE / "rcci_law.c",)
INCLUDES = (f"-I{NATIVE}", f"-I{DAQP / 'include'}")
DAQP_FLAGS = ("-O3", "-DPROFILING", "-fassociative-math", "-fno-signed-zeros", "-fno-trapping-math",
              "-D_POSIX_C_SOURCE=199309L", "-fPIC")
LAW_FLAGS = ("-std=c99", "-O3", "-Wall", "-Wextra", "-ffp-contract=off", "-fno-math-errno", "-fPIC")


def _run(cmd: Sequence[str]) -> None:
    proc = subprocess.run(list(cmd), capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"compiling the native law failed ({' '.join(map(str, cmd))}):\n{proc.stderr}")


def _key(cc: str, flags: Sequence[str], files: Sequence[Path]) -> str:
    """SHA-256 over the compiler's path, the flags and the files (sources and headers): a cache key."""
    h = hashlib.sha256(repr((cc, tuple(flags))).encode())
    for path in files:
        h.update(path.name.encode() + b"\0" + path.read_bytes())
    return h.hexdigest()[:16]


def _compile_group(out: Path, sources: Sequence[Path], flags: Sequence[str], cc: str) -> list[Path]:
    """``sources`` compiled into the folder ``out`` unless it is there (the compilers run in parallel)."""
    objects = [out / (src.stem + ".o") for src in sources]
    if all(o.is_file() for o in objects):
        return objects
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix="objects-", dir=out.parent))
    with ThreadPoolExecutor(max_workers=os.cpu_count() or 1) as pool:
        list(pool.map(lambda src: _run([cc, *flags, *INCLUDES, "-c", str(src), "-o", str(tmp / (src.stem + ".o"))]),
                      sources))
    try:
        tmp.rename(out)               # atomic: a concurrent build leaves the first complete folder
    except OSError:
        shutil.rmtree(tmp, ignore_errors=True)
    return objects


def compile_objects(cache_dir, cc: str) -> list[Path]:
    """Object files of DAQP and of the law, each group in ``cache_dir/<group>-<key>/`` (key: compiler, flags,
    sources and headers), compiled unless present."""
    cache = Path(cache_dir)
    headers = sorted((DAQP / "include").glob("*.h"))
    daqp = _compile_group(cache / f"daqp-{_key(cc, DAQP_FLAGS, [*DAQP_SOURCES, *headers])}", DAQP_SOURCES,
                          DAQP_FLAGS, cc)
    law_files = [*LAW_SOURCES, NATIVE / "rcci_law.h", *headers]
    law = _compile_group(cache / f"law-{_key(cc, LAW_FLAGS, law_files)}", LAW_SOURCES, LAW_FLAGS, cc)
    return daqp + law


def link_law(design_c, objects: Sequence[Path], out, cc: str, main: Sequence[Path] = ()) -> Path:
    """Link ``design_c`` (one generated design source, or several with distinct symbols; each with its header
    beside it) and ``objects`` into ``out``: a shared library, or a program if ``main`` names C sources with
    a ``main`` function."""
    designs = [Path(design_c)] if isinstance(design_c, (str, Path)) else [Path(p) for p in design_c]
    kind = [] if main else ["-shared"]
    includes = sorted({f"-I{p.parent}" for p in designs})
    _run([cc, *LAW_FLAGS, *INCLUDES, *includes, *kind, *map(str, designs), *map(str, main),
          *map(str, objects), "-lm", "-o", str(out)])
    return Path(out)
