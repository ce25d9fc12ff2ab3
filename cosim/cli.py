"""Command line: ``rcci-cosim`` (also ``python -m cosim``)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import List, Optional

from cosim import build as build_mod
from cosim.fmu_io import FMUError

EXIT_OK, EXIT_FAIL, EXIT_USAGE = 0, 1, 2


def _build(args) -> int:
    for path in build_mod.build(args.only, Path(args.out)):
        print(f"built {path}")
    return EXIT_OK


def _validate(args) -> int:
    from cosim import contract
    from cosim.fmu_io import read_description

    md = read_description(args.fmu)
    kind = contract.guess_contract(md) if args.contract == "auto" else args.contract
    problems = [f"fmpy: {p}" for p in build_mod.fmpy_problems(args.fmu)]
    problems += [f"{kind} contract: {p}" for p in contract.check(md, kind)]
    for p in problems:
        print(p)
    print(f"{args.fmu}: {len(problems)} problem(s) (fmpy validation + {kind} interface contract)")
    return EXIT_FAIL if problems else EXIT_OK


def ensure_fmus(names, out_dir: Path) -> List[Path]:
    """Paths of our FMUs in ``out_dir``, building those that are missing."""
    missing = [n for n in names if not (out_dir / f"{n}.fmu").is_file()]
    if missing:
        print(f"building {', '.join(missing)} into {out_dir} ...")
        build_mod.build(missing, out_dir)
    return [out_dir / f"{n}.fmu" for n in names]


def _demo(args) -> int:
    from cosim.openloop import run_openloop
    from cosim.plotting import plot_cycles

    plant = Path(args.plant) if args.plant else ensure_fmus(["RCCIEngine"], Path(build_mod.DEFAULT_OUT))[0]
    out = Path(args.out)
    csv = run_openloop(plant, out / "openloop.csv")
    png = plot_cycles(csv, [("CA50",), ("IMEP",), ("T_soc",), ("P_soc",), ("SOI",), ("FQ",)], out / "openloop.png",
                      title=f"Open-loop steps around the operating point ({plant.name})")
    print(f"results: {csv}\nplot:    {png}")
    return EXIT_OK


def _linearize(args) -> int:
    from cosim import linearize as lin

    plant = Path(args.plant) if args.plant else ensure_fmus(["RCCIEngine"], Path(build_mod.DEFAULT_OUT))[0]
    u0 = None if args.soi is None and args.fq is None else [args.soi, args.fq]
    if u0 is not None and None in u0:
        raise ValueError("give both --soi and --fq, or neither")
    model = lin.identify(plant, u0=u0, cycles=args.cycles, seed=args.seed)
    path = lin.write_model(model, args.out)
    print(lin.summary(model))
    print(f"wrote {path}")
    return EXIT_OK


def _controller_path(value: Optional[str]) -> Path:
    """--controller: a path, or the name of one of our controller FMUs (PSSC, DSMC)."""
    if value is None or value in ("PSSC", "DSMC"):
        return ensure_fmus([value or "PSSC"], Path(build_mod.DEFAULT_OUT))[0]
    return Path(value)


def _run(args) -> int:
    from cosim import master, metrics
    from cosim.plotting import plot_runs
    from cosim.scenario import load_map, load_scenario, parse_overrides

    scenario = load_scenario(args.scenario or "fig2")
    plant = Path(args.plant) if args.plant else ensure_fmus(["RCCIEngine"], Path(build_mod.DEFAULT_OUT))[0]
    controller = _controller_path(args.controller)
    cmap = load_map(args.map) if args.map else None
    out = Path(args.out) if args.out else Path("results") / scenario.name
    try:
        result = master.run(plant, controller, scenario, out, order=args.order, cmap=cmap,
                            overrides=parse_overrides(args.set), cycles=args.cycles)
    except master.CosimError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_FAIL
    print(f"{scenario.name}: {result.cycles_done} cycles of {result.plant} + {result.controller} "
          f"({result.order}, loop delay {master.DELAY[result.order]} cycle(s)) in {result.seconds:.1f} s")
    print(metrics.format_table(metrics.compute(result.csv)))
    print(f"results:  {result.csv}\nmetadata: {result.meta}")
    if args.plot:
        png = plot_runs([result.csv], result.csv.with_suffix(".png"), labels=[result.controller],
                        title=f"{scenario.name}: {scenario.description or ''}".strip(": "))
        print(f"plot:     {png}")
    return EXIT_OK


def _paper(args) -> int:
    from cosim import paper

    out = Path(args.out)
    fmus = Path(args.fmus)
    plant = Path(args.plant) if args.plant else ensure_fmus(["RCCIEngine"], fmus)[0]
    ctrls = dict(zip(paper.CONTROLLERS, ensure_fmus(list(paper.CONTROLLERS), fmus)))
    results = paper.run_all(plant, ctrls, out, scenarios=args.only or paper.SCENARIOS, cycles=args.cycles,
                            order=args.order)
    summary = paper.write_summary(results, out, header=f"Plant `{plant}`, controllers "
                                  + ", ".join(f"`{p}`" for p in ctrls.values())
                                  + f", step order {args.order or 'gauss-seidel'}.")
    rows = paper.claims(results)
    held = sum(r["holds"] for r in rows)
    print(f"summary: {summary} ({held} of {len(rows)} paper claims hold with our plant)")
    print(f"figures: {', '.join(str(out / f'{n}.png') for n in results)}")
    return EXIT_OK


def _plot(args) -> int:
    from cosim.plotting import plot_runs

    csvs = [Path(c) for c in args.csv]
    for c in csvs:
        if not c.is_file():
            raise OSError(f"{c}: no such file")
    png = Path(args.out) if args.out else csvs[0].with_name("overlay.png") if len(csvs) > 1 else csvs[0].with_suffix(".png")
    labels = args.labels or [f"{c.parent.name}/{c.stem}" if len(csvs) > 1 else c.stem for c in csvs]
    if len(labels) != len(csvs):
        raise ValueError(f"--labels: {len(labels)} label(s) for {len(csvs)} CSV file(s)")
    print(f"plot: {plot_runs(csvs, png, title=args.title or '', labels=labels)}")
    return EXIT_OK


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="rcci-cosim",
        description="FMI co-simulation of RCCI engines with predictive second-order sliding control (PSSC).",
    )
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    b = sub.add_parser("build", help="build our FMUs (default into models/fmu/)")
    b.add_argument("--out", default=str(build_mod.DEFAULT_OUT), help="output folder (default: %(default)s)")
    b.add_argument("--only", nargs="+", metavar="NAME", choices=list(build_mod.SPECS),
                   help=f"build only these ({', '.join(build_mod.SPECS)})")
    b.set_defaults(func=_build)

    v = sub.add_parser("validate", help="fmpy validation plus the interface-contract check; exit 1 on any problem")
    v.add_argument("fmu", help="path of the .fmu")
    v.add_argument("--contract", choices=["auto", "plant", "controller"], default="auto",
                   help="contract to check against (default: guessed from the inputs)")
    v.set_defaults(func=_validate)

    d = sub.add_parser("demo", help="open-loop input steps on the engine FMU: writes a CSV and a plot")
    d.add_argument("--plant", help="engine FMU (default: ours, built if missing)")
    d.add_argument("--out", default="results/demo", help="output folder (default: %(default)s)")
    d.set_defaults(func=_demo)

    li = sub.add_parser("linearize", help="identify the linear design model x(k+1) = A x(k) + B u(k) from an engine FMU")
    li.add_argument("--plant", help="engine FMU (default: ours, built if missing)")
    li.add_argument("--out", default="models/rcci_linear.json", help="output JSON (default: %(default)s)")
    li.add_argument("--soi", type=float, help="operating-point SOI [CAD bTDC] (default: the FMU's start value)")
    li.add_argument("--fq", type=float, help="operating-point FQ [mg/cycle] (default: the FMU's start value)")
    li.add_argument("--cycles", type=int, default=1500, help="excitation cycles (default: %(default)s)")
    li.add_argument("--seed", type=int, default=2018, help="excitation seed (default: %(default)s)")
    li.set_defaults(func=_linearize)

    r = sub.add_parser(
        "run", help="closed-loop co-simulation of a plant FMU with a controller FMU over a scenario",
        description="Co-simulate a scenario cycle by cycle (one doStep = one engine cycle, h = 120/N_e s) and "
                    "write <out>/<controller>.csv (FMI cross-check CSV), <controller>.json (metadata) and "
                    "<controller>_timing.csv (solve times). Without arguments: scenario fig2 with our PSSC "
                    "and engine FMUs, built first if missing. Exit 1 if an FMU fails during the run "
                    "(results so far are kept), 2 for unusable input.")
    r.add_argument("scenario", nargs="?", help="scenario name in models/scenarios/ or a .toml path (default: fig2)")
    r.add_argument("--plant", help="engine FMU (default: ours, models/fmu/RCCIEngine.fmu)")
    r.add_argument("--controller", help="controller FMU path, or PSSC / DSMC for ours (default: PSSC)")
    r.add_argument("--map", metavar="FILE", help="connection map (TOML) from contract names to the FMUs' names, "
                   "with optional scale and offset (see cosim/scenario.py)")
    r.add_argument("--order", choices=["gauss-seidel", "jacobi"],
                   help="step order: gauss-seidel (default; 1 cycle loop delay, as the design model assumes) "
                        "or jacobi (both FMUs from one snapshot; 2 cycles loop delay)")
    r.add_argument("--cycles", type=int, metavar="N", help="cycles to run (default: the scenario's)")
    r.add_argument("--set", action="append", metavar="FMU.NAME=VALUE", default=[],
                   help="parameter override, e.g. --set plant.cv_CA50=2 --set controller.FQ_min=19 (repeatable)")
    r.add_argument("--out", metavar="DIR", help="output folder (default: results/<scenario>)")
    r.add_argument("--plot", action="store_true", help="also write <out>/<controller>.png")
    r.set_defaults(func=_run)

    pa = sub.add_parser(
        "paper", help="every scenario with PSSC and DSMC: figures and results/paper/summary.md",
        description="Run fig2, fig3, fig4a, fig4b, fig5a, fig5b with our PSSC and DSMC FMUs; write the runs, "
                    "one PNG per scenario in the paper's layout (CA50, IMEP, SOI, FQ) and summary.md with our "
                    "metrics beside the paper's claims.")
    pa.add_argument("--plant", help="engine FMU (default: ours)")
    pa.add_argument("--fmus", default=str(build_mod.DEFAULT_OUT), metavar="DIR",
                    help="folder of our RCCIEngine, PSSC and DSMC FMUs, built there if missing (default: %(default)s)")
    pa.add_argument("--out", default="results/paper", help="output folder (default: %(default)s)")
    pa.add_argument("--only", nargs="+", metavar="SCENARIO", help="run only these scenarios")
    pa.add_argument("--cycles", type=int, metavar="N", help="cycles per run (default: each scenario's)")
    pa.add_argument("--order", choices=["gauss-seidel", "jacobi"], help="step order (default: gauss-seidel)")
    pa.set_defaults(func=_paper)

    pl = sub.add_parser("plot", help="overlay result CSVs in the paper's layout (CA50, IMEP, SOI, FQ)",
                        description="Overlay closed-loop result CSVs written by 'run' or 'paper'.")
    pl.add_argument("csv", nargs="+", help="result CSV file(s)")
    pl.add_argument("--out", metavar="PNG", help="output PNG (default: beside the first CSV)")
    pl.add_argument("--labels", nargs="+", help="legend labels, one per CSV (default: folder/file names)")
    pl.add_argument("--title", help="figure title")
    pl.set_defaults(func=_plot)
    return p


def main(argv: Optional[List[str]] = None) -> int:
    args = parser().parse_args(argv)
    if not getattr(args, "func", None):
        parser().print_help()
        return EXIT_USAGE
    try:
        return args.func(args)
    except FMUError as exc:  # a failing FMI call has a status; an unusable file or name has none
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_FAIL if getattr(exc, "status", None) is not None else EXIT_USAGE
    except (ValueError, RuntimeError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
