"""What several subcommands share: the step-timeout and --set options, the preview option's help, and the
resolution of a closed loop's scenario, FMUs, map and overrides from the arguments."""
from __future__ import annotations

import argparse

from cosim.runtime.isolation import DEFAULT_STEP_TIMEOUT

PREVIEW_HELP = ("preview targets the controller uses, 0 .. 10 (its parameter 'preview'; default: its horizon N, "
                "for a controller with preview inputs)")


def check_step_timeout(value: float) -> float:
    """--step-timeout: seconds >= 0 (0 = no limit), else ValueError (exit 2)."""
    if not value >= 0 or value == float("inf"):
        raise ValueError(f"--step-timeout {value:g}: give seconds >= 0 (0 = no limit)")
    return value


def add_step_timeout(p: argparse.ArgumentParser) -> None:
    p.add_argument("--step-timeout", type=float, default=DEFAULT_STEP_TIMEOUT, metavar="SECONDS",
                   help="a run ends (as a failing FMU) if an FMU does not return from one FMI call within this "
                        "time (default: %(default)g; 0 = no limit)")


def set_item(text: str) -> str:
    """argparse type of ``--set``: ``FMU.NAME=VALUE`` as one word, checked as it is read (so that
    ``--set plant.cv_CA50 2`` names the syntax instead of taking ``2`` for a scenario)."""
    from cosim.loop.scenario import ScenarioError, parse_override

    try:
        parse_override(text)
    except ScenarioError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def add_set(p: argparse.ArgumentParser, help: str) -> None:
    p.add_argument("--set", action="append", metavar="FMU.NAME=VALUE", default=[], type=set_item, help=help)


def loop_inputs(args, default_scenario: str):
    """(scenario, plant FMU, controller (:class:`cosim.tools.build.ControllerFMU`), map or None, overrides) of a
    closed-loop subcommand's arguments (``scenario``, ``--plant``, ``--controller``, ``--map``, ``--set``); our
    FMUs are built if missing (a native controller's variant for the scenario and ``--set``)."""
    from cosim.loop.scenario import load_map, load_scenario, parse_overrides
    from cosim.tools import build as build_mod

    scenario = load_scenario(args.scenario or default_scenario)
    overrides = parse_overrides(args.set)
    plant = build_mod.plant_fmu(args.plant)
    controller = build_mod.controller_for(args.controller, scenario, overrides)
    cmap = load_map(args.map) if args.map else None
    return scenario, plant, controller, cmap, overrides
