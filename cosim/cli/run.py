"""``rcci-cosim run``: one closed-loop co-simulation of a scenario."""
from __future__ import annotations

import sys
from pathlib import Path

from cosim.cli.common import PREVIEW_HELP, add_set, add_step_timeout, check_step_timeout, loop_inputs
from cosim.runtime.exits import EXIT_OK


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
    add_set(r, "parameter override, e.g. --set plant.cv_CA50=2 --set controller.FQ_min=19 (repeatable)")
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

    scenario, plant, chosen, cmap, overrides = loop_inputs(args, "fig2")
    controller = chosen.path
    out = Path(args.out) if args.out else Path("results") / scenario.name
    check_step_timeout(args.step_timeout)
    # a mismatch refused before a worker starts; the worker resolves the plan (once) and prints its warnings
    plan.require_interfaces(plant, [controller], scenario, cmap, overrides)
    spec = jobs.JobSpec(str(scenario.path), str(plant), str(controller), str(out), order=args.order,
                        cycles=args.cycles, map=args.map, set=args.set, step_timeout=args.step_timeout,
                        strict=args.strict, preview=args.preview, controller_variant=chosen.variant)
    result = jobs.run_job(spec)
    if not result.ok:
        print(f"error: {result.error}", file=sys.stderr)
        return result.exit_code
    r = result.run
    print(f"{scenario.name}: {r['cycles_done']} cycles of {r['plant']} + {r['controller']} "
          f"({r['order']}, loop delay {plan.DELAY[r['order']]} cycle(s)) in {r['seconds']:.1f} s")
    m = r["metrics"]
    print(metrics.format_table(m))
    note = offset_note(m, controller, result.meta)
    if note:
        print(note)
    print(f"results:  {result.csv}\nmetadata: {result.meta}")
    if args.plot:
        png = plot_runs([result.csv], Path(result.csv).with_suffix(".png"), labels=[r["controller"]],
                        title=f"{scenario.name}: {scenario.description or ''}".strip(": "))
        print(f"plot:     {png}")
    return EXIT_OK


def offset_note(m: dict, controller, meta_path) -> str:
    """Why a run of a controller without a disturbance estimate (``offset_free`` off: the paper's PSSC and
    DSMC) ends with steady offsets on targets it deems reachable, and what removes them ('' if none)."""
    import json

    from cosim.fmi.fmu_io import read_description
    from cosim.loop import metrics

    offsets = metrics.steady_offsets(m)
    start = {v.name: v.start for v in read_description(controller).modelVariables}
    offset_free = json.loads(Path(meta_path).read_text())["parameters"]["controller"].get(
        "offset_free", start.get("offset_free"))
    if not offsets or offset_free is None or str(offset_free).lower() in ("true", "1"):
        return ""
    units = {"CA50": "CAD", "IMEP": "kPa"}
    found = "; ".join(f"{name} " + ", ".join(f"{s['ss_error']:+.2f} (cycles {s['cycle']}-{s['end_cycle']})"
                                             for s in segs) + f" {units[name]}" for name, segs in offsets.items())
    return (f"note: steady offsets on targets the controller deems reachable: {found}. This controller "
            "has no disturbance estimate (offset_free off, as the paper's PSSC), so the error of its linear "
            "design model on the nonlinear plant stays as a steady offset (the paper's Fig. 2 shows it too). "
            "The PSSC+ (--controller PSSC+: offset-free filter and the plant's steady-state map) removes it on "
            "every reachable target; a target the plant cannot reach stays out of reach (see the scenario's "
            "description).")
