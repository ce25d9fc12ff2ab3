"""``rcci-cosim regress``: record a baseline, or compare exchanged FMUs against one."""
from __future__ import annotations

from pathlib import Path

from cosim.cli.common import add_loop_options, check_step_timeout
from cosim.runtime.exits import EXIT_FAIL, EXIT_OK
from cosim.tools import build as build_mod


def add_parser(sub) -> None:
    rg = sub.add_parser(
        "regress", help="record reference results, or compare exchanged FMUs against them (exit 1 on a deviation)",
        description="--record DIR: run the scenarios with our (or the given) FMUs and store CSV + metadata per "
                    "scenario and controller plus manifest.json. --baseline DIR: rerun them with the exchanged "
                    "FMU(s), each run in its own process, and compare every signal cycle by cycle within "
                    "|y - y_ref| <= abs + rel*|y_ref| (defaults in cosim/tools/regress.py); print a table per run, "
                    "write <report>/report.md and a PNG per failing signal. Exit 0 pass, 1 fail, 2 unusable input.")
    rg.add_argument("--record", metavar="DIR", help="record a baseline into DIR")
    rg.add_argument("--baseline", metavar="DIR", help="compare against the baseline in DIR")
    add_loop_options(rg, "plant", "controller", "map", notes={"plant": "the exchanged one",
                                                              "map": "for the exchanged FMU(s)"},
                     controller=dict(nargs="+", help="(exchanged) controller FMU; with --record one or more "
                                                     "(PSSC, DSMC, PSSC+ or paths; default: PSSC DSMC)"))
    rg.add_argument("--compare-to", metavar="LABEL",
                    help="baseline controller the candidate controller replaces (default: the one of its model name)")
    rg.add_argument("--scenarios", nargs="+", metavar="SCENARIO", help="only these scenarios (default: all)")
    rg.add_argument("--tolerance", action="append", metavar="SIGNAL=ABS,REL", default=[],
                    help="tolerance band of a signal, e.g. CA50=0.01,1e-4 (repeatable)")
    rg.add_argument("--ignore", nargs="+", metavar="SIGNAL", help="signals not compared")
    rg.add_argument("--report", metavar="DIR", help="report folder (default: results/regress)")
    add_loop_options(rg, "cycles", "order", "fmus", notes={
        "cycles": "--record only", "order": "--record only", "fmus": "for the side not exchanged"})
    rg.add_argument("--jobs", type=int, metavar="N", help="runs in parallel (default: CPUs, at most 4)")
    add_loop_options(rg, "step_timeout")
    rg.set_defaults(func=command)


def command(args) -> int:
    from cosim.tools import regress
    from cosim.runtime.jobs import default_workers

    tolerances = regress.parse_tolerances(args.tolerance)
    if args.jobs is not None and args.jobs < 1:
        raise ValueError(f"--jobs {args.jobs}: must be >= 1")
    jobs = args.jobs or default_workers()
    step_timeout = check_step_timeout(args.step_timeout)
    if bool(args.record) == bool(args.baseline):
        raise ValueError("give either --record DIR or --baseline DIR")
    cmap = Path(args.map) if args.map else None
    if cmap is not None and not cmap.is_file():
        raise OSError(f"{cmap}: no such file")
    if args.record:
        plant, ctrls, scenarios = regress.record_inputs(args.plant, args.controller, args.scenarios, fmus=args.fmus,
                                                        cmap=cmap)
        manifest = regress.record(args.record, plant, ctrls, scenarios, cycles=args.cycles, order=args.order,
                                  cmap=cmap, tolerances=tolerances, jobs=jobs, step_timeout=step_timeout)
        print(f"baseline: {Path(args.record) / regress.MANIFEST} ({len(manifest['entries'])} runs)")
        return EXIT_OK
    if args.cycles or args.order:
        raise ValueError("--cycles and --order belong to --record (a comparison reruns the baseline's)")
    if args.controller and len(args.controller) > 1:
        raise ValueError("--controller: one candidate controller FMU per comparison")
    controller = None
    if args.controller:
        controller = build_mod.controller_fmu(args.controller[0])
    report = regress.compare(args.baseline, plant=Path(args.plant) if args.plant else None, controller=controller,
                             cmap=cmap, scenarios=args.scenarios, tolerances=tolerances, ignore=args.ignore or (),
                             report_dir=args.report, compare_to=args.compare_to, jobs=jobs, fmus=args.fmus,
                             step_timeout=step_timeout)
    failed = [c for c in report.comparisons if not c.ok]
    print(f"{'PASS' if report.ok else 'FAIL'}: {len(report.comparisons) - len(failed)} of "
          f"{len(report.comparisons)} runs inside their tolerance bands; report: {report.markdown}")
    return EXIT_OK if report.ok else EXIT_FAIL
