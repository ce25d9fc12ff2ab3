"""Command line: ``rcci-cosim`` (also ``python -m cosim``): the parser, assembled from one module per
subcommand (each defines its arguments and its ``command``), and the dispatch."""
from __future__ import annotations

import argparse
import sys
from typing import List, Optional

from cosim.cli import (build, campaign, demo, export_ssp, fuzz, linearize, paper, plot, regress, run,
                       validate)
from cosim.runtime.exits import EXIT_USAGE, REPORTED, classify, exit_code

#: the subcommands in the order ``--help`` lists them
COMMANDS = (build, validate, demo, linearize, run, paper, plot, regress, campaign, export_ssp, fuzz)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="rcci-cosim",
        description="FMI co-simulation of RCCI engines with predictive second-order sliding control (PSSC).",
    )
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    for command in COMMANDS:
        command.add_parser(sub)
    return p


def main(argv: Optional[List[str]] = None) -> int:
    args = parser().parse_args(argv)
    if not getattr(args, "func", None):
        parser().print_help()
        return EXIT_USAGE
    try:
        return args.func(args)
    except REPORTED as exc:  # one line; anything else is an internal error (cosim.__main__.entry)
        print(f"error: {classify(exc)[1]}", file=sys.stderr)
        return exit_code(exc)


if __name__ == "__main__":
    sys.exit(main())
