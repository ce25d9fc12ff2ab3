"""The progress line of every long task: a run's cycles, a campaign's jobs, a fuzz run's sequences.

On a terminal one line, redrawn in place (``\\r``) from ``after`` s on, at most every
``every`` s, ended by :meth:`Progress.close`. Elsewhere nothing, or with ``log`` one
line per tenth of the total (a log file keeps a campaign's course).
"""
from __future__ import annotations

import sys
import time
from typing import Optional

#: characters of the bar
WIDTH = 30


class Progress:
    """Progress of ``total`` steps; the default line is ``label [####      ] k/total unit, rate/s``."""

    def __init__(self, total: int, label: str = "", stream=None, after: float = 2.0,
                 enabled: Optional[bool] = None, *, unit: str = "cycles", every: float = 0.1, log: bool = False):
        self.total, self.label, self.unit = max(1, total), label, unit
        self.stream = stream if stream is not None else sys.stdout
        self.enabled = (hasattr(self.stream, "isatty") and self.stream.isatty()) if enabled is None else enabled
        self.start = time.perf_counter()
        self.after, self.every, self.log = after, every, log
        self._next, self.shown, self._decile = 0.0, False, -1

    def elapsed(self) -> float:
        """Seconds since the start."""
        return time.perf_counter() - self.start

    def bar(self, k: int) -> str:
        """``[####      ]``: the part ``k`` of the total."""
        return f"[{'#' * int(WIDTH * k / self.total):<{WIDTH}}]"

    def line(self, k: int, now: float) -> str:
        rate = k / now if now > 0 else 0.0
        return f"{self.label} {self.bar(k)} {k}/{self.total} {self.unit}, {rate:,.0f}/s"

    def update(self, k: int, line: Optional[str] = None) -> None:
        """Show that ``k`` steps are done (``line``: the text to show instead of :meth:`line`'s)."""
        if not self.enabled:
            decile = int(10 * k / self.total)
            if self.log and (decile != self._decile or k >= self.total):
                self._decile = decile
                self.stream.write((line if line is not None else self.line(k, self.elapsed())) + "\n")
                self.stream.flush()
            return
        now = self.elapsed()
        if now < self.after or now < self._next:
            return
        self._next = now + self.every
        self.stream.write("\r" + (line if line is not None else self.line(k, now)))
        self.stream.flush()
        self.shown = True

    def close(self) -> None:
        """End the line (only if one was drawn)."""
        if self.shown:
            self.stream.write("\n")
            self.stream.flush()
