"""``rcci-cosim export-ssp``: the closed loop as an SSP 1.0 file."""
from __future__ import annotations

import sys
from pathlib import Path

from cosim.cli.common import add_loop_options, loop_inputs
from cosim.runtime.exits import EXIT_FAIL, EXIT_OK


def add_parser(sub) -> None:
    ex = sub.add_parser(
        "export-ssp", help="write the closed loop as an SSP 1.0 file (SystemStructure.ssd + resources/*.fmu)",
        description="Export plant + controller in closed loop as SSP 1.0: components, connectors, connections, "
                    "the scenario's parameters as parameter bindings, the targets as bound start values of the "
                    "controller inputs (SSP 1.0 has no time tables: the targets of one cycle), default experiment "
                    "with step = one engine cycle. Validated against fmpy's SSP schema; runs in fmpy.ssp.")
    add_loop_options(ex, "plant", "controller", scenario="fig4a")
    ex.add_argument("--out", default="loop.ssp", metavar="SSP", help="output file (default: %(default)s)")
    ex.add_argument("--target-cycle", type=int, default=1, metavar="K",
                    help="take the (constant) targets of this cycle of the scenario (default: 1)")
    add_loop_options(ex, "cycles", "map", "set", notes={
        "cycles": "the default experiment's",
        "map": "connectors and parameters take the FMUs' names, unit conversions become LinearTransformations"})
    ex.set_defaults(func=command)


def command(args) -> int:
    from cosim.tools import ssp
    from cosim.loop.plan import require_interfaces

    scenario, plant, controller, cmap, overrides = loop_inputs(args)
    require_interfaces(plant, [controller], scenario, cmap, overrides)
    out = ssp.export(plant, controller, scenario, Path(args.out), cycles=args.cycles, overrides=overrides,
                     target_cycle=args.target_cycle, cmap=cmap)
    problems = ssp.validate(out.path)
    for note in out.notes:
        print(f"note: {note}")
    if problems:
        for p in problems:
            print(p, file=sys.stderr)
        return EXIT_FAIL
    print(f"wrote {out.path} (SSP 1.0, validates against fmpy's SystemStructureDescription.xsd): "
          f"{out.cycles} cycles of h = {out.h:g} s, targets CA50 = {out.targets['CA50']:g} CAD, "
          f"IMEP = {out.targets['IMEP']:g} kPa")
    return EXIT_OK
