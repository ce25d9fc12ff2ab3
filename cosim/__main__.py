"""``python -m cosim`` and the ``rcci-cosim`` console script."""
import sys
import traceback

from cosim.cli.main import main
from cosim.fmi.fmu_io import exit_process
from cosim.runtime.exits import EXIT_FAIL, EXIT_INTERRUPTED, EXIT_OK


def _exit_code(exc: SystemExit) -> int:
    """The status ``sys.exit(x)`` would give: None -> 0, an int as is, anything else printed -> 1."""
    if exc.code is None:
        return EXIT_OK
    if isinstance(exc.code, int) and not isinstance(exc.code, bool):
        return exc.code
    print(exc.code, file=sys.stderr)
    return EXIT_FAIL


def entry() -> None:
    """Run the CLI and leave through exit_process (see cosim.fmi.fmu_io) on every path.

    Once FMUs were loaded, a normal interpreter exit runs pythonfmu's
    exit-time finalizer, which reads freed memory; so not only a normal return
    but also ``SystemExit`` (argparse), ``KeyboardInterrupt`` (exit 130) and an
    unexpected exception (traceback on stderr, exit 1) end through it.
    """
    try:
        code = main()
    except SystemExit as exc:
        code = _exit_code(exc)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        code = EXIT_INTERRUPTED
    except BaseException:  # an internal error: show it, then leave the safe way
        traceback.print_exc()
        code = EXIT_FAIL
    exit_process(EXIT_OK if code is None else code if isinstance(code, int) else EXIT_FAIL)


if __name__ == "__main__":
    entry()
