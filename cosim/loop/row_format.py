"""A CSV row of numbers formatted in C exactly as Python formats it (``native/row_format.c``), optional.

Formatting the floats of a row with ``repr`` is the largest cost of a result row (about half a
microsecond per full-precision float); the C function writes the same bytes, each float as the shortest
decimal that reads back to it (Ryu, ``native/vendor/ryu``, Apache 2.0 / Boost licence) laid out as
``repr`` lays it out, and each integer column as ``%d`` writes it. It is compiled once per source version
with the C compiler fmpy would use, into ``row_format/`` of the cache (:func:`cosim.fmi.binaries.cache_root`).
Without a compiler, where the build fails, or with ``RCCI_ROW_FORMAT=python`` in the environment,
:func:`formatter` returns None and the caller formats with Python (:mod:`cosim.loop.results`).
"""
from __future__ import annotations

import ctypes
import hashlib
import os
import struct
import tempfile
from pathlib import Path
from typing import Callable, Optional, Sequence

SOURCE = Path(__file__).resolve().parent / "native" / "row_format.c"
VENDOR = SOURCE.parent / "vendor"
#: the longest text of one value (a float's repr is at most 24 characters, an integer's 20)
_VALUE_BYTES = 32

_library: Optional[ctypes.CDLL] = None
_tried = False


def _sources() -> list:
    return [SOURCE, *sorted((VENDOR / "ryu").glob("*.[ch]"))]


def library() -> Optional[ctypes.CDLL]:
    """The compiled formatter (built on first use, then loaded from the cache), or None (module docstring)."""
    global _library, _tried
    if os.environ.get("RCCI_ROW_FORMAT") == "python":
        return None
    if _tried:
        return _library
    _tried = True
    from cosim.fmi.binaries import cache_root
    from cosim.fmi.c_build import SourceGroup, c_compiler, compile_binary

    cc = c_compiler()
    if cc is None or os.name == "nt":
        return None
    key = hashlib.sha256(b"".join(p.read_bytes() for p in _sources()) + cc.encode()).hexdigest()[:16]
    target = cache_root() / "row_format" / f"row_format_{key}.so"
    try:
        if not target.is_file():
            target.parent.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=target.parent) as tmp:
                built = Path(tmp) / target.name
                compile_binary(SOURCE.parent, [SourceGroup((SOURCE.name,), ("-O2", "-std=c99"))], "linux", cc, built,
                               include_dirs=[str(VENDOR)], export_all=True)
                os.replace(built, target)  # atomic: another process may build the same file at once
        _library = ctypes.CDLL(str(target))
    except (OSError, RuntimeError):
        _library = None
    return _library


def formatter(integer: Sequence[bool]) -> Optional[Callable[[tuple], Optional[memoryview]]]:
    """A function giving the text of one row (``len(integer)`` numbers; ``integer[i]``: column ``i`` is an
    integer column) as a memoryview valid until its next call, or None for a row it leaves to Python (an
    integer column's value that is not finite or not below 2^63 in magnitude); None if there is no C
    formatter. Every value of a column that is not an integer column must be a float."""
    lib = library()
    if lib is None:
        return None
    n = len(integer)
    fn = ctypes.CFUNCTYPE(ctypes.c_int)(ctypes.cast(lib.rcci_format_row, ctypes.c_void_p).value)
    mask = (ctypes.c_ubyte * n)(*[1 if i else 0 for i in integer])
    out = ctypes.create_string_buffer(_VALUE_BYTES * n + 2)
    view, count, pack = memoryview(out), ctypes.c_int(n), struct.Struct(f"={n}d").pack

    def text(values: tuple) -> Optional[memoryview]:
        length = fn(pack(*values), mask, count, out)
        return view[:length] if length >= 0 else None

    return text
