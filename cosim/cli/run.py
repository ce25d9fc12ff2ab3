"""``rcci-cosim run``: one closed-loop co-simulation of a scenario."""
from __future__ import annotations

import sys
from pathlib import Path

from cosim.cli.common import add_loop_options, check_step_timeout, loop_inputs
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
    add_loop_options(r, "plant", "controller", "map", "order", "cycles", "set", "strict", "preview", scenario="fig2")
    r.add_argument("--out", metavar="DIR", help="output folder (default: results/<scenario>)")
    r.add_argument("--plot", action="store_true", help="also write <out>/<controller>.png")
    add_loop_options(r, "step_timeout")
    r.set_defaults(func=command)


def command(args) -> int:
    from cosim.runtime import jobs
    from cosim.loop import metrics, plan
    from cosim.tools.plotting import plot_runs

    scenario, plant, controller, cmap, overrides = loop_inputs(args)
    out = Path(args.out) if args.out else Path("results") / scenario.name
    check_step_timeout(args.step_timeout)
    # a mismatch refused before a worker starts; the worker resolves the plan (once) and prints its warnings
    plan.require_interfaces(plant, [controller], scenario, cmap, overrides)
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
    m = r["metrics"]
    print(metrics.format_table(m))
    note = metrics.offset_note(m, metrics.run_offset_free(result.meta, controller))
    if note:
        print(note)
    print(f"results:  {result.csv}\nmetadata: {result.meta}")
    if args.plot:
        png = plot_runs([result.csv], Path(result.csv).with_suffix(".png"), labels=[r["controller"]],
                        title=f"{scenario.name}: {scenario.description or ''}".strip(": "))
        print(f"plot:     {png}")
    return EXIT_OK

