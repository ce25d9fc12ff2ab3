"""``python -m cosim`` and the ``rcci-cosim`` console script."""
from cosim.cli import main
from cosim.fmu_io import exit_process


def entry() -> None:
    """Run the CLI, then leave through exit_process (see cosim.fmu_io)."""
    exit_process(main())


if __name__ == "__main__":
    entry()
