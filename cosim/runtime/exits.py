"""Exit statuses of every command, and the one policy that maps an outcome or an exception to one.

0 ok; 1 a failing FMU (an FMI call failed, it crashed or hung, a non-finite output) or a
check that found something; 2 unusable input (a file, a name, a value); 130 Ctrl-C
(128 + SIGINT, as a shell reports it). The CLI (:func:`cosim.cli.main.main`) and the
worker processes (:mod:`cosim.runtime.isolation`) classify an exception the same way,
with :func:`classify`.
"""
from __future__ import annotations

from typing import Tuple

from cosim.fmi.fmu_io import FMUError

EXIT_OK, EXIT_FAIL, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130

#: what each exit status means, for every command (the docs' table of exit codes is generated from it)
EXIT_MEANINGS = {
    EXIT_OK: "success",
    EXIT_FAIL: "a failed check (validation, regression, fuzz finding), or a failing FMU: an error status, a NaN "
               "on a coupled output, a crash or a hang",
    EXIT_USAGE: "unusable input: bad arguments, a missing file, an FMU that does not fulfil its interface contract",
    EXIT_INTERRUPTED: "interrupted (Ctrl-C); every row computed so far is kept",
}

#: exit status per outcome of a task or job (see :class:`cosim.runtime.isolation.Outcome`)
EXIT_CODES = {"completed": EXIT_OK, "failed": EXIT_FAIL, "crashed": EXIT_FAIL, "timeout": EXIT_FAIL,
              "unusable": EXIT_USAGE, "interrupted": EXIT_INTERRUPTED}

#: exceptions that report a user's problem in one line (anything else is an internal error)
REPORTED = (FMUError, ValueError, RuntimeError, OSError)


def classify(exc: BaseException) -> Tuple[str, str]:
    """(outcome status, one-line message) of an exception: a failing FMI call (an FMUError with a
    ``status``) is ``failed``; an unusable file, name or value (an FMUError without one, ValueError,
    RuntimeError, OSError) is ``unusable``; anything else is ``failed``, an internal error."""
    if isinstance(exc, FMUError):
        return ("failed" if getattr(exc, "status", None) is not None else "unusable"), str(exc)
    if isinstance(exc, REPORTED):
        return "unusable", str(exc)
    return "failed", f"internal error: {type(exc).__name__}: {exc}"


def exit_code(exc: BaseException) -> int:
    """The exit status of a command that ended with ``exc`` (see :func:`classify`)."""
    return EXIT_CODES[classify(exc)[0]]
