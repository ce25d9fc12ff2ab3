"""What several subcommands share: the options naming a closed loop's inputs and settings (declared once,
:data:`LOOP_OPTIONS`), their checks, and the resolution of a closed loop's scenario, FMUs, map and overrides
from the arguments."""
from __future__ import annotations

import argparse
from typing import Dict, Optional

from cosim.runtime.isolation import DEFAULT_STEP_TIMEOUT
from cosim.tools.build import DEFAULT_OUT as DEFAULT_FMUS


def check_step_timeout(value: float) -> float:
    """--step-timeout: seconds >= 0 (0 = no limit), else ValueError (exit 2)."""
    if not value >= 0 or value == float("inf"):
        raise ValueError(f"--step-timeout {value:g}: give seconds >= 0 (0 = no limit)")
    return value


def set_item(text: str) -> str:
    """argparse type of ``--set``: ``FMU.NAME=VALUE`` as one word, checked as it is read (so that
    ``--set plant.cv_CA50 2`` names the syntax instead of taking ``2`` for a scenario)."""
    from cosim.loop.scenario import ScenarioError, parse_override

    try:
        parse_override(text)
    except ScenarioError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


STEP_ORDERS = ["gauss-seidel", "jacobi"]

#: the options that name a closed loop's inputs and settings, declared once for every subcommand that takes
#: them: name -> (flag, argparse keyword arguments); :func:`add_loop_options` adds them
LOOP_OPTIONS = {
    "plant": ("--plant", dict(metavar="FMU", help="engine FMU (default: ours, built if missing)")),
    "controller": ("--controller", dict(metavar="FMU", help="controller FMU path, or PSSC / DSMC / PSSC+ for ours "
                                                            "(default: PSSC)")),
    "map": ("--map", dict(metavar="FILE", help="connection map (TOML) from contract names to the FMUs' names, "
                                               "with optional unit, scale and offset (see cosim/loop/scenario.py)")),
    "set": ("--set", dict(action="append", metavar="FMU.NAME=VALUE", default=[], type=set_item,
                          help="parameter override, e.g. --set plant.cv_CA50=2 --set controller.FQ_min=19 "
                               "(repeatable)")),
    "order": ("--order", dict(choices=STEP_ORDERS, help="step order: gauss-seidel (default; 1 cycle loop delay, as "
                              "the design model assumes) or jacobi (both FMUs from one snapshot; 2 cycles loop "
                              "delay)")),
    "cycles": ("--cycles", dict(type=int, metavar="N", help="cycles per run (default: the scenario's)")),
    "strict": ("--strict", dict(action="store_true", help="a warning about the inputs is an error (exit 2): a "
                                "mapped variable without a unit, a scenario [plant]/[controller] key the FMU "
                                "lacks")),
    "preview": ("--preview", dict(type=int, metavar="K", help="preview targets the controller uses, 0 .. 10 (its "
                                  "parameter 'preview'; default: its horizon N, for a controller with preview "
                                  "inputs)")),
    "fmus": ("--fmus", dict(metavar="DIR", help=f"folder of our FMUs, built there if missing "
                                                f"(default: {DEFAULT_FMUS})")),
    "step_timeout": ("--step-timeout", dict(type=float, default=DEFAULT_STEP_TIMEOUT, metavar="SECONDS",
                                            help="a run ends (as a failing FMU) if an FMU does not return from "
                                                 "one FMI call within this time (default: %(default)g; 0 = no "
                                                 "limit)")),
}


def add_loop_options(p: argparse.ArgumentParser, *names: str, scenario: Optional[str] = None,
                     notes: Optional[Dict[str, str]] = None, **overrides: dict) -> None:
    """Add the :data:`LOOP_OPTIONS` ``names`` to ``p``, in that order. ``scenario``: also the optional
    positional ``scenario`` with that default. ``notes``: what an option means in this subcommand, appended
    to its shared help; ``overrides``: argparse keyword arguments of an option that differ here
    (``controller=dict(nargs="+")``)."""
    if scenario is not None:
        p.add_argument("scenario", nargs="?", default=scenario,
                       help=f"scenario name in models/scenarios/ or a .toml path (default: {scenario})")
    for name in names:
        flag, kwargs = LOOP_OPTIONS[name]
        kwargs = {**kwargs, **overrides.get(name, {})}
        if notes and name in notes:
            kwargs["help"] = f"{kwargs['help']}; {notes[name]}"
        p.add_argument(flag, **kwargs)


def loop_inputs(args):
    """(scenario, plant FMU, controller (:class:`cosim.tools.build.ControllerFMU`), map or None, overrides) of a
    closed-loop subcommand's arguments (``scenario``, ``--plant``, ``--controller``, ``--map``, ``--set``); our
    FMUs are built if missing (a native controller's variant for the scenario and ``--set``)."""
    from cosim.loop.scenario import load_map, load_scenario, parse_overrides
    from cosim.tools import build as build_mod

    scenario = load_scenario(args.scenario)
    overrides = parse_overrides(args.set)
    controller = build_mod.controller_for(args.controller, scenario, overrides)  # a bad name refused before a build
    plant = build_mod.plant_fmu(args.plant)
    cmap = load_map(args.map) if args.map else None
    return scenario, plant, controller, cmap, overrides
