"""Result files: FMI cross-check CSV written row by row, flushed.

The first column is ``time`` [s]; Booleans are written as 0/1 so that
``fmpy.util.read_csv`` reads every column back. Floats are written with
``repr`` (shortest exact round trip), so equal runs give byte-identical files.
Each row reaches the file in one unbuffered write (a system call per row, no
buffer in the process), so a crash of the process loses nothing already written.
:func:`read_results` reads them back.
"""
from __future__ import annotations

import warnings
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from cosim.loop import row_format


def _literal(value) -> str:
    if isinstance(value, bool):
        return "1" if value else "0"
    if isinstance(value, int):
        return str(value)
    return repr(float(value))


class ResultWriter:
    """Streams rows to ``path``; a crash loses nothing already written.

    ``integers``: columns whose values are written as integers (``%d``: a Boolean as 0/1, a float
    truncated as ``int`` does) by :meth:`write_row`; every other value as its ``repr``. ``floats``: every
    other column (``time`` included) holds a float, which lets :mod:`cosim.loop.row_format` write the rows
    (checked on the first row: one that holds anything else is formatted by Python, as are all after it)."""

    def __init__(self, path, columns: Sequence[str], integers: Sequence[str] = (), floats: bool = False):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.columns = list(columns)
        names = ["time"] + self.columns
        #: the bytes format of one row (time first), applied with ``%`` to a tuple: one call formats the row
        #: (``%a`` of an int or a float is its ``repr``)
        self.row_format = b",".join(b"%d" if c in integers else b"%a" for c in names) + b"\n"
        self._native = row_format.formatter([c in integers for c in names]) if floats else None
        self._float_columns = [i for i, c in enumerate(names) if c not in integers]
        self._text = self._first_text if self._native is not None else None
        self._file = open(self.path, "wb", buffering=0)
        self.write_line(",".join(f'"{c}"' for c in names))

    def write(self, time: float, values: Mapping[str, object]) -> None:
        self.write_line(",".join([_literal(time)] + [_literal(values[c]) for c in self.columns]))

    def write_row(self, values: tuple) -> None:
        """One row: the time, then the value of each column in order, as ints and floats (:attr:`row_format`)."""
        text = self._text
        data = text(values) if text is not None else None
        self.write_bytes(self.row_format % values if data is None else data)

    def _first_text(self, values: tuple):
        """The C formatter's text of the first row, and the formatter for the rows after it, if the row's float
        columns hold floats; else None from now on (Python formats)."""
        self._text = self._native if all(type(values[i]) is float for i in self._float_columns) else None
        return self._text(values) if self._text is not None else None

    def write_line(self, line: str) -> None:
        """Write ``line`` and a newline to the file (:meth:`write_bytes`)."""
        self.write_bytes((line + "\n").encode("utf-8"))

    def write_bytes(self, data: bytes) -> None:
        """Write ``data`` to the file: one system call, repeated only if the system writes part of it."""
        done = self._file.write(data)
        while done < len(data):
            done += self._file.write(data[done:])

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def read_results(path) -> np.ndarray:
    """A result CSV as a structured array of float64 columns (``fmpy.util.read_csv``'s layout).

    Bit-identical to ``fmpy.util.read_csv`` on our files (one number per
    field), at a fraction of its peak memory: fmpy builds a Python tuple per
    row, ``numpy.loadtxt`` parses straight into the array (``benchmarks/soak.py`` measures it).
    """
    path = Path(path)
    with open(path, encoding="utf-8") as f:
        names = [n.strip().strip('"') for n in f.readline().rstrip("\n").split(",")]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # a header-only file: no rows
        raw = np.loadtxt(path, delimiter=",", skiprows=1, dtype=np.float64, ndmin=2)
    dtype = np.dtype([(n, np.float64) for n in names])
    if raw.size == 0:
        return np.empty(0, dtype=dtype)
    return np.ascontiguousarray(raw).view(dtype)[:, 0]  # rows of floats seen as records, no copy
