"""cosim.loop.progress.Progress: the progress bar of a long run (the quiet case: tests/test_master.py)."""
from __future__ import annotations

import io

from cosim.loop import progress


def test_progress_bar_draws_when_enabled_and_ends_the_line():
    stream = io.StringIO()
    bar = progress.Progress(100, "fig2", stream=stream, after=0.0, enabled=True)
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
    bar = progress.Progress(100, "x", stream=stream, after=3600.0, enabled=True)
    bar.update(50)
    bar.close()
    assert stream.getvalue() == ""  # a short run never shows a bar, and close adds no empty line


def test_progress_in_a_file_logs_the_first_step_then_one_line_per_tenth():
    stream = io.StringIO()
    bar = progress.Progress(20, stream=stream, enabled=False, log=True)
    for k in range(1, 21):
        bar.update(k, f"{k} of 20")
    bar.close()
    assert stream.getvalue().splitlines() == [f"{k} of 20" for k in [1, *range(2, 21, 2)]]
