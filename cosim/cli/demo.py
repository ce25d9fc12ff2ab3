"""``rcci-cosim demo``: open-loop input steps on the engine FMU, a CSV and a plot."""
from __future__ import annotations

from pathlib import Path

from cosim.cli.common import EXIT_OK
from cosim.tools import build as build_mod


def add_parser(sub) -> None:
    d = sub.add_parser("demo", help="open-loop input steps on the engine FMU: writes a CSV and a plot")
    d.add_argument("--plant", help="engine FMU (default: ours, built if missing)")
    d.add_argument("--out", default="results/demo", help="output folder (default: %(default)s)")
    d.set_defaults(func=command)


def command(args) -> int:
    from cosim.runtime import isolation
    from cosim.tools.plotting import plot_cycles

    plant = build_mod.plant_fmu(args.plant)
    out = Path(args.out)
    csv = out / "openloop.csv"
    isolation.call("cosim.tools.openloop:run_openloop", {"plant_path": plant, "csv_path": csv}, {"plant": plant}, csv=csv)
    png = plot_cycles(csv, [("CA50",), ("IMEP",), ("T_soc",), ("P_soc",), ("SOI",), ("FQ",)], out / "openloop.png",
                      title=f"Open-loop steps around the operating point ({plant.name})")
    print(f"results: {csv}\nplot:    {png}")
    return EXIT_OK
