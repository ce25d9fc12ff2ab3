"""cosim.loop.master.Progress: the progress bar of a long run (the quiet case: tests/test_master.py)."""
from __future__ import annotations

import io

from cosim.loop import master


def test_progress_bar_draws_when_enabled_and_ends_the_line():
    stream = io.StringIO()
    bar = master.Progress(100, "fig2", stream=stream, after=0.0, enabled=True)
    bar.update(50)
    text = stream.getvalue()
    assert text.startswith("\rfig2 [") and "#" * 15 + " " * 15 + "]" in text and "50/100 cycles" in text
    assert not text.endswith("\n")  # one line, redrawn in place
    bar.update(51)  # within 0.1 s of the last draw: not redrawn
    assert stream.getvalue() == text
    bar.close()
    assert stream.getvalue() == text + "\n"


def test_progress_bar_waits_before_drawing():
    stream = io.StringIO()
    bar = master.Progress(100, "x", stream=stream, after=3600.0, enabled=True)
    bar.update(50)
    bar.close()
    assert stream.getvalue() == ""  # a short run never shows a bar, and close adds no empty line
