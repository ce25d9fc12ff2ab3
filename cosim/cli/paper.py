"""``rcci-cosim paper``: every scenario with PSSC, DSMC and PSSC+, figures and the paper summary."""
from __future__ import annotations

from pathlib import Path

from cosim.cli.common import DEFAULT_FMUS, add_loop_options, check_step_timeout
from cosim.runtime.exits import EXIT_OK
from cosim.tools import build as build_mod


def add_parser(sub) -> None:
    pa = sub.add_parser(
        "paper", help="every scenario with PSSC, DSMC and PSSC+: figures and results/paper/summary.md",
        description="Run fig2, fig3, fig4a, fig4b, fig5a, fig5b with our PSSC, DSMC and PSSC+ FMUs; write the runs, "
                    "one PNG per scenario in the paper's layout (CA50, IMEP, SOI, FQ) and summary.md with our "
                    "metrics beside the paper's claims.")
    add_loop_options(pa, "plant", "fmus", notes={"fmus": "RCCIEngine, PSSC, DSMC and PSSCplus"})
    pa.add_argument("--out", default="results/paper", help="output folder (default: %(default)s)")
    pa.add_argument("--only", nargs="+", metavar="SCENARIO", help="run only these scenarios")
    add_loop_options(pa, "cycles", "order", "preview", "step_timeout")
    pa.set_defaults(func=command)


def command(args) -> int:
    from cosim.loop.scenario import load_scenario
    from cosim.tools import paper

    for name in args.only or ():  # an unknown scenario is refused before the FMUs are built
        load_scenario(name)
    out = Path(args.out)
    fmus = Path(args.fmus or DEFAULT_FMUS)
    plant = build_mod.plant_fmu(args.plant, fmus)
    results = paper.run_all(plant, {c: c for c in paper.CONTROLLERS}, out, scenarios=args.only or paper.SCENARIOS,
                            cycles=args.cycles, order=args.order, preview=args.preview,
                            step_timeout=check_step_timeout(args.step_timeout), fmus=fmus)
    summary = paper.write_summary(results, out, header=f"Plant `{plant}`, controllers "
                                  + ", ".join(f"`{p}`" for p in paper.controller_files(results))
                                  + f", step order {args.order or 'gauss-seidel'}.")
    rows = paper.claims(results)
    held = sum(r["verdict"] == "yes" for r in rows)
    partly = sum(r["verdict"] == "partly" for r in rows)
    print(f"summary: {summary} ({held} of {len(rows)} paper claims hold with our plant, {partly} partly)")
    print(f"figures: {', '.join(str(out / f'{n}.png') for n in results)}")
    return EXIT_OK
