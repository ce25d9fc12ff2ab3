"""``rcci-cosim`` / ``python -m cosim`` leave through cosim.fmi.fmu_io.exit_process on every path.

Once FMUs were loaded, a normal interpreter exit runs pythonfmu's exit-time
finalizer, which reads freed memory (see cosim/fmi/fmu_io.py). The tests replace
exit_process by a recorder and main by what each path raises.
"""
from __future__ import annotations

import pytest

import cosim.__main__ as entry_mod
from cosim.cli import main as cli


class _Left(Exception):
    """Raised by the recording exit_process: entry() would end the process here."""


def _raiser(exc):
    def main():
        raise exc
    return main


@pytest.mark.parametrize("main, argv, code, err_text", [
    (lambda: 0, [], 0, None),
    (lambda: 1, [], 1, None),
    (cli.main, ["rcci-cosim", "--no-such-option"], 2, "unrecognized arguments: --no-such-option"),  # argparse
    (cli.main, ["rcci-cosim", "--help"], 0, None),
    (_raiser(SystemExit(None)), [], 0, None),
    (_raiser(SystemExit("fatal: gave up")), [], 1, "fatal: gave up"),
    (_raiser(KeyboardInterrupt()), [], 130, "interrupted"),
    (_raiser(ZeroDivisionError("internal bug")), [], 1, "ZeroDivisionError: internal bug"),
], ids=["return-0", "return-1", "argparse-error", "help", "exit-none", "exit-message", "ctrl-c", "bug"])
def test_every_exit_goes_through_exit_process(monkeypatch, capsys, main, argv, code, err_text):
    calls = []

    def recording_exit(c):
        calls.append(c)
        raise _Left

    monkeypatch.setattr(entry_mod, "main", main)
    monkeypatch.setattr(entry_mod, "exit_process", recording_exit)
    if argv:
        monkeypatch.setattr("sys.argv", argv)
    with pytest.raises(_Left):
        entry_mod.entry()
    assert calls == [code]
    err = capsys.readouterr().err
    if err_text is not None:
        assert err_text in err, err
    assert ("Traceback" in err) == (err_text == "ZeroDivisionError: internal bug")  # only a bug shows one
