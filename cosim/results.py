"""Result files: FMI cross-check CSV written row by row, flushed.

The first column is ``time`` [s]; Booleans are written as 0/1 so that
``fmpy.util.read_csv`` reads every column back. Floats are written with
``repr`` (shortest exact round trip), so equal runs give byte-identical files.
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence


def _literal(value) -> str:
    if isinstance(value, bool):
        return "1" if value else "0"
    if isinstance(value, int):
        return str(value)
    return repr(float(value))


class ResultWriter:
    """Streams rows to ``path``; a crash loses nothing already written."""

    def __init__(self, path, columns: Sequence[str]):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.columns = list(columns)
        self._file = open(self.path, "w", encoding="utf-8", newline="\n")
        self._file.write(",".join(f'"{c}"' for c in ["time"] + self.columns) + "\n")
        self._file.flush()

    def write(self, time: float, values: Mapping[str, object]) -> None:
        row = [_literal(time)] + [_literal(values[c]) for c in self.columns]
        self._file.write(",".join(row) + "\n")
        self._file.flush()

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
