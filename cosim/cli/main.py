"""Command line: ``rcci-cosim`` (also ``python -m cosim``): the parser, assembled from one module per
subcommand (each defines its arguments and its ``command``), and the dispatch."""
from __future__ import annotations

import argparse
import sys
from typing import Dict, List, Optional, Tuple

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


def subcommands(p: Optional[argparse.ArgumentParser] = None) -> Dict[str, Tuple[str, argparse.ArgumentParser]]:
    """The subcommands of ``p`` (default :func:`parser`) in ``--help``'s order: name -> (one-line help, parser).
    argparse has no public way to list them; this is the one place that reads its internals."""
    p = parser() if p is None else p
    for action in p._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {a.dest: a.help or "" for a in action._choices_actions}
            return {name: (helps.get(name, ""), sub) for name, sub in action.choices.items()}
    return {}


def options(p: argparse.ArgumentParser) -> List[argparse.Action]:
    """The arguments ``p`` defines, as argparse actions (``option_strings``, ``help``, ...), ``-h`` included."""
    return list(p._actions)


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
