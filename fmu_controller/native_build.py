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
LAW_FLAGS = ("-std=c99", "-O2", "-Wall", "-Wextra", "-ffp-contract=off", "-fno-math-errno", "-fPIC")


def _run(cmd: Sequence[str]) -> None:
    proc = subprocess.run(list(cmd), capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"compiling the native law failed ({' '.join(map(str, cmd))}):\n{proc.stderr}")


def objects_key(cc: str) -> str:
    """SHA-256 over the compiler's path, the flags and every source and header: the objects' cache key."""
    h = hashlib.sha256(repr((cc, DAQP_FLAGS, LAW_FLAGS)).encode())
    for path in (*DAQP_SOURCES, *LAW_SOURCES, *sorted((DAQP / "include").glob("*.h")), NATIVE / "rcci_law.h"):
        h.update(path.name.encode() + b"\0" + path.read_bytes())
    return h.hexdigest()


def compile_objects(cache_dir, cc: str) -> list[Path]:
    """Object files of DAQP and the law in ``cache_dir/<objects_key>/``: compiled there unless present (the
    compilers run in parallel, one per core)."""
    out = Path(cache_dir) / objects_key(cc)[:16]
    jobs = [(s, DAQP_FLAGS) for s in DAQP_SOURCES] + [(s, LAW_FLAGS) for s in LAW_SOURCES]
    objects = [out / (src.stem + ".o") for src, _ in jobs]
    if all(o.is_file() for o in objects):
        return objects
    Path(cache_dir).mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix="objects-", dir=Path(cache_dir)))
    with ThreadPoolExecutor(max_workers=os.cpu_count() or 1) as pool:
        list(pool.map(lambda job: _run([cc, *job[1], *INCLUDES, "-c", str(job[0]), "-o",
                                        str(tmp / (job[0].stem + ".o"))]), jobs))
    try:
        tmp.rename(out)               # atomic: a concurrent build leaves the first complete folder
    except OSError:
        shutil.rmtree(tmp, ignore_errors=True)
    return objects


def link_law(design_c, objects: Sequence[Path], out, cc: str, main: Sequence[Path] = ()) -> Path:
    """Link ``design_c`` (with its header beside it) and ``objects`` into ``out``: a shared library, or a
    program if ``main`` names C sources with a ``main`` function."""
    design_c = Path(design_c)
    kind = [] if main else ["-shared"]
    _run([cc, *LAW_FLAGS, *INCLUDES, f"-I{design_c.parent}", *kind, str(design_c), *map(str, main),
          *map(str, objects), "-lm", "-o", str(out)])
    return Path(out)
