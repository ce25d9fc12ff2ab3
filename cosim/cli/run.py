"""``rcci-cosim run``: one closed-loop co-simulation of a scenario."""
from __future__ import annotations

import sys
from pathlib import Path

from cosim.cli.common import EXIT_OK, PREVIEW_HELP, add_step_timeout, check_step_timeout
from cosim.tools import build as build_mod


def add_parser(sub) -> None:
    r = sub.add_parser(
        "run", help="closed-loop co-simulation of a plant FMU with a controller FMU over a scenario",
        description="Co-simulate a scenario cycle by cycle (one doStep = one engine cycle, h = 120/N_e s) and "
                    "write <out>/<controller>.csv (FMI cross-check CSV), <controller>.json (metadata) and "
                    "<controller>_timing.csv (solve times). Without arguments: scenario fig2 with our PSSC "
                    "and engine FMUs, built first if missing. The FMUs run in an isolated worker process. "
                    "Exit 1 if an FMU fails, crashes or hangs during the run (results so far are kept), "
                    "2 for unusable input, 130 on Ctrl-C (results so far are kept).")
    r.add_argument("scenario", nargs="?", help="scenario name in models/scenarios/ or a .toml path (default: fig2)")
    r.add_argument("--plant", help="engine FMU (default: ours, models/fmu/RCCIEngine.fmu)")
    r.add_argument("--controller", help="controller FMU path, or PSSC / DSMC / PSSC+ for ours (default: PSSC)")
    r.add_argument("--map", metavar="FILE", help="connection map (TOML) from contract names to the FMUs' names, "
                   "with optional scale and offset (see cosim/loop/scenario.py)")
    r.add_argument("--order", choices=["gauss-seidel", "jacobi"],
                   help="step order: gauss-seidel (default; 1 cycle loop delay, as the design model assumes) "
                        "or jacobi (both FMUs from one snapshot; 2 cycles loop delay)")
    r.add_argument("--cycles", type=int, metavar="N", help="cycles to run (default: the scenario's)")
    r.add_argument("--set", action="append", metavar="FMU.NAME=VALUE", default=[],
                   help="parameter override, e.g. --set plant.cv_CA50=2 --set controller.FQ_min=19 (repeatable)")
    r.add_argument("--strict", action="store_true",
                   help="a scenario [plant]/[controller] key the FMU lacks is an error (exit 2), not a warning")
    r.add_argument("--preview", type=int, metavar="K", help=PREVIEW_HELP)
    r.add_argument("--out", metavar="DIR", help="output folder (default: results/<scenario>)")
    r.add_argument("--plot", action="store_true", help="also write <out>/<controller>.png")
    add_step_timeout(r)
    r.set_defaults(func=command)


def command(args) -> int:
    from cosim.runtime import jobs
    from cosim.loop import metrics, plan
    from cosim.tools.plotting import plot_runs
    from cosim.loop.scenario import load_map, load_scenario, parse_overrides

    scenario = load_scenario(args.scenario or "fig2")
    plant = build_mod.plant_fmu(args.plant)
    controller = build_mod.controller_fmu(args.controller)
    cmap = load_map(args.map) if args.map else None
    out = Path(args.out) if args.out else Path("results") / scenario.name
    overrides = parse_overrides(args.set)
    check_step_timeout(args.step_timeout)
    plan.require_interfaces(plant, [controller], scenario, cmap, overrides)
    # resolved here too, so that unusable input is refused before a worker starts
    run_plan = plan.make_plan(plant, controller, scenario, order=args.order, cmap=cmap, overrides=overrides,
                              cycles=args.cycles, strict=args.strict, preview=args.preview)
    for line in run_plan.warnings:
        print(line, file=sys.stderr)
    spec = jobs.JobSpec(str(scenario.path), str(plant), str(controller), str(out), order=args.order,
                        cycles=args.cycles, map=args.map, set=args.set, step_timeout=args.step_timeout,
                        strict=args.strict, preview=args.preview)
    result = jobs.run_job(spec)
    if not result.ok:
        print(f"error: {result.error}", file=sys.stderr)
        return result.exit_code
    r = result.run
    print(f"{scenario.name}: {r['cycles_done']} cycles of {r['plant']} + {r['controller']} "
          f"({r['order']}, loop delay {plan.DELAY[r['order']]} cycle(s)) in {r['seconds']:.1f} s")
    print(metrics.format_table(metrics.compute(result.csv)))
    print(f"results:  {result.csv}\nmetadata: {result.meta}")
    if args.plot:
        png = plot_runs([result.csv], Path(result.csv).with_suffix(".png"), labels=[r["controller"]],
                        title=f"{scenario.name}: {scenario.description or ''}".strip(": "))
        print(f"plot:     {png}")
    return EXIT_OK
