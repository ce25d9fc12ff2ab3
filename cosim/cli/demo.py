"""``rcci-cosim demo``: open-loop input steps on the engine FMU, a CSV and a plot."""
from __future__ import annotations

import sys
from pathlib import Path

from cosim.cli.common import add_loop_options
from cosim.runtime.exits import EXIT_OK
from cosim.tools import build as build_mod


def add_parser(sub) -> None:
    d = sub.add_parser("demo", help="open-loop input steps on the engine FMU: writes a CSV and a plot")
    add_loop_options(d, "plant", "map", notes={"map": "its [plant] table"})
    d.add_argument("--out", default="results/demo", help="output folder (default: %(default)s)")
    d.set_defaults(func=command)


def command(args) -> int:
    from cosim.loop.scenario import load_map
    from cosim.runtime import isolation
    from cosim.tools import openloop
    from cosim.tools.plotting import plot_cycles

    plant = build_mod.plant_fmu(args.plant)
    links = load_map(args.map).get("plant", {}) if args.map else None
    side, _, _ = openloop.plant_side(plant, links)  # the plant contract check, before a worker starts
    for line in side.warnings:
        print(line, file=sys.stderr)
    out = Path(args.out)
    csv = out / "openloop.csv"
    isolation.call(openloop.run_openloop, {"plant_path": plant, "csv_path": csv, "map_file": args.map},
                   {"plant": plant}, csv=csv)
    shown = [(n,) for n in ("CA50", "IMEP", "T_soc", "P_soc") if side.has(n)] + [("SOI",), ("FQ",)]
    png = plot_cycles(csv, shown, out / "openloop.png",
                      title=f"Open-loop steps around the operating point ({plant.name})")
    print(f"results: {csv}\nplot:    {png}")
    return EXIT_OK
