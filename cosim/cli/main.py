"""Command line: ``rcci-cosim`` (also ``python -m cosim``)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import List, Optional

from cosim.tools import build as build_mod
from cosim.fmi.fmu_io import FMUError
from cosim.runtime.isolation import DEFAULT_STEP_TIMEOUT

EXIT_OK, EXIT_FAIL, EXIT_USAGE = 0, 1, 2


def _build(args) -> int:
    if args.model:
        paths = build_mod.build_for_model(args.model, Path(args.out) if args.out else None,
                                          args.only or tuple(build_mod.OUR_CONTROLLERS))
    else:
        paths = build_mod.build(args.only, Path(args.out or build_mod.DEFAULT_OUT))
    for path in paths:
        print(f"built {path}")
    return EXIT_OK


def _validate(args) -> int:
    from cosim.loop import contract
    from cosim.fmi.fmu_io import binary_info, fmi_major, parse_description
    from cosim.loop.scenario import load_map
    from cosim.fmi.units import undefined_common_unit

    md = parse_description(args.fmu)  # unreadable: exit 2; a wrong FMI version is a problem below
    cmap = load_map(args.map) if args.map else {}
    kind = contract.guess_contract(md, cmap) if args.contract == "auto" else args.contract
    fmpy_found = build_mod.fmpy_problems(args.fmu)
    notes = [f"note: fmpy: {p} (read as the common unit {undefined_common_unit(p)!r}, see cosim/fmi/units.py)"
             for p in fmpy_found if undefined_common_unit(p)]
    problems = [f"fmpy: {p}" for p in fmpy_found if not undefined_common_unit(p)]
    problems += [f"{kind} contract: {p}" for p in contract.interface_problems(md, kind, cmap.get(kind))]
    if md.coSimulation is not None and fmi_major(md) in ("2", "3"):
        info = binary_info(args.fmu, md)  # no binary for this platform and no way to compile one: exit 2
        if info["compiled_from_sources"]:
            notes.append(f"note: no {info['platform']} binary shipped; compiled from its sources/ into {info['cache']}")
    if not problems:
        for port, c in contract.conversions(md, kind, cmap.get(kind)).items():
            if c.source != "identity":
                notes.append(f"unit conversion: {port} [{c.contract_unit}] = {c.scale:g} * FMU [{c.fmu_unit}]"
                             + (f" + {c.offset:g}" if c.offset else "") + f" ({'from the map' if c.source == 'map' else 'by unit meaning'})")
    for line in notes + problems:
        print(line)
    via = f", through {args.map}" if args.map else ""
    print(f"{args.fmu}: {len(problems)} problem(s) (fmpy validation + {kind} interface contract{via})")
    return EXIT_FAIL if problems else EXIT_OK


def _demo(args) -> int:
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


def _linearize(args) -> int:
    from cosim.runtime import isolation
    from cosim.tools import linearize as lin

    plant = build_mod.plant_fmu(args.plant)
    u0 = None if args.soi is None and args.fq is None else [args.soi, args.fq]
    if u0 is not None and None in u0:
        raise ValueError("give both --soi and --fq, or neither")
    if args.map:
        from cosim.loop.scenario import load_map

        load_map(args.map)  # an unusable map: exit 2 before a worker starts
    amplitudes = {k: v for k, v in (("amplitude_SOI", args.amplitude_soi), ("amplitude_FQ", args.amplitude_fq))
                  if v is not None}
    model = isolation.call("cosim.tools.linearize:identify", {"plant_path": plant, "u0": u0, "cycles": args.cycles,
                                                        "seed": args.seed, "map_file": args.map, **amplitudes},
                           {"plant": plant})
    path = lin.write_model(model, args.out)
    print(lin.summary(model))
    print(f"wrote {path}")
    return EXIT_OK


def _run(args) -> int:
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
    _step_timeout(args.step_timeout)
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


def _step_timeout(value: float) -> float:
    """--step-timeout: seconds >= 0 (0 = no limit), else ValueError (exit 2)."""
    if not value >= 0 or value == float("inf"):
        raise ValueError(f"--step-timeout {value:g}: give seconds >= 0 (0 = no limit)")
    return value


def _add_step_timeout(p: argparse.ArgumentParser) -> None:
    p.add_argument("--step-timeout", type=float, default=DEFAULT_STEP_TIMEOUT, metavar="SECONDS",
                   help="a run ends (as a failing FMU) if an FMU does not return from one FMI call within this "
                        "time (default: %(default)g; 0 = no limit)")


def _paper(args) -> int:
    from cosim.tools import paper

    out = Path(args.out)
    fmus = Path(args.fmus)
    plant = build_mod.plant_fmu(args.plant, fmus)
    ctrls = dict(zip(paper.CONTROLLERS, build_mod.ensure_fmus(list(paper.CONTROLLERS), fmus)))
    results = paper.run_all(plant, ctrls, out, scenarios=args.only or paper.SCENARIOS, cycles=args.cycles,
                            order=args.order, preview=args.preview, step_timeout=_step_timeout(args.step_timeout))
    summary = paper.write_summary(results, out, header=f"Plant `{plant}`, controllers "
                                  + ", ".join(f"`{p}`" for p in ctrls.values())
                                  + f", step order {args.order or 'gauss-seidel'}.")
    rows = paper.claims(results)
    held = sum(r["verdict"] == "yes" for r in rows)
    partly = sum(r["verdict"] == "partly" for r in rows)
    print(f"summary: {summary} ({held} of {len(rows)} paper claims hold with our plant, {partly} partly)")
    print(f"figures: {', '.join(str(out / f'{n}.png') for n in results)}")
    return EXIT_OK


def _plot(args) -> int:
    from cosim.tools.plotting import plot_runs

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


def _campaign(args) -> int:
    from cosim.tools.campaign import run_campaign

    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers {args.workers}: must be >= 1")
    return run_campaign(args.file, Path(args.out) if args.out else None, workers=args.workers, dask=args.dask,
                        map_path=args.map, fmus_dir=Path(args.fmus) if args.fmus else None,
                        step_timeout=_step_timeout(args.step_timeout))


def _regress(args) -> int:
    from cosim.tools import regress
    from cosim.runtime.jobs import default_workers

    tolerances = regress.parse_tolerances(args.tolerance)
    if args.jobs is not None and args.jobs < 1:
        raise ValueError(f"--jobs {args.jobs}: must be >= 1")
    jobs = args.jobs or default_workers()
    step_timeout = _step_timeout(args.step_timeout)
    if bool(args.record) == bool(args.baseline):
        raise ValueError("give either --record DIR or --baseline DIR")
    cmap = Path(args.map) if args.map else None
    if cmap is not None and not cmap.is_file():
        raise OSError(f"{cmap}: no such file")
    if args.record:
        from cosim.loop.plan import require_interfaces
        from cosim.loop.scenario import load_map, load_scenario

        fmus = Path(args.fmus) if args.fmus else Path(build_mod.DEFAULT_OUT)
        plant = build_mod.plant_fmu(args.plant, fmus)
        if args.controller:
            ctrls = {label: build_mod.controller_fmu(c) for c, label in regress.controller_labels(args.controller).items()}
        else:
            ctrls = dict(zip(regress.DEFAULT_CONTROLLERS, build_mod.ensure_fmus(list(regress.DEFAULT_CONTROLLERS), fmus)))
        scenarios = args.scenarios or list(regress.DEFAULT_SCENARIOS)
        links = load_map(cmap) if cmap else {}
        for sc in scenarios:
            require_interfaces(plant, list(ctrls.values()), load_scenario(sc), links)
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


def _export_ssp(args) -> int:
    from cosim.tools import ssp
    from cosim.loop.plan import require_interfaces
    from cosim.loop.scenario import load_scenario, parse_overrides

    scenario = load_scenario(args.scenario or "fig4a")
    plant = build_mod.plant_fmu(args.plant)
    controller = build_mod.controller_fmu(args.controller)
    overrides = parse_overrides(args.set)
    require_interfaces(plant, [controller], scenario, None, overrides)
    out = ssp.export(plant, controller, scenario, Path(args.out), cycles=args.cycles, overrides=overrides,
                     target_cycle=args.target_cycle)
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


PREVIEW_HELP = ("preview targets the controller uses, 0 .. 10 (its parameter 'preview'; default: its horizon N, "
                "for a controller with preview inputs)")


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="rcci-cosim",
        description="FMI co-simulation of RCCI engines with predictive second-order sliding control (PSSC).",
    )
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    b = sub.add_parser("build", help="build our FMUs (default into models/fmu/); --model: PSSC, DSMC and PSSC+ "
                       "designed on another engine's model")
    b.add_argument("--out", help=f"output folder (default: {build_mod.DEFAULT_OUT}, with --model "
                   f"{build_mod.DEFAULT_OUT}/<model stem>)")
    b.add_argument("--only", nargs="+", metavar="NAME", choices=list(build_mod.SPECS),
                   help=f"build only these ({', '.join(build_mod.SPECS)}; with --model: PSSC, DSMC)")
    b.add_argument("--model", metavar="MODEL.json",
                   help="design model (from `rcci-cosim linearize`): build the PSSC and DSMC FMUs on it, with its "
                        "operating point, bounds and terminal set; the FMU description names the model and engine")
    b.set_defaults(func=_build)

    v = sub.add_parser("validate", help="fmpy validation plus the interface-contract check; exit 1 on any problem")
    v.add_argument("fmu", help="path of the .fmu")
    v.add_argument("--contract", choices=["auto", "plant", "controller"], default="auto",
                   help="contract to check against (default: guessed from the inputs, through the map)")
    v.add_argument("--map", metavar="FILE", help="connection map (TOML) from contract names to the FMU's names, "
                   "as for run")
    v.set_defaults(func=_validate)

    d = sub.add_parser("demo", help="open-loop input steps on the engine FMU: writes a CSV and a plot")
    d.add_argument("--plant", help="engine FMU (default: ours, built if missing)")
    d.add_argument("--out", default="results/demo", help="output folder (default: %(default)s)")
    d.set_defaults(func=_demo)

    li = sub.add_parser("linearize", help="identify the linear design model x(k+1) = A x(k) + B u(k) from an engine FMU")
    li.add_argument("--plant", help="engine FMU (default: ours, built if missing)")
    li.add_argument("--out", default="models/rcci_linear.json", help="output JSON (default: %(default)s)")
    li.add_argument("--map", metavar="FILE", help="connection map (TOML, its [plant] table) from contract names to "
                    "the engine FMU's names, as for run; units are converted by meaning")
    li.add_argument("--soi", type=float, help="operating-point SOI [CAD bTDC] (default: the FMU's start value)")
    li.add_argument("--fq", type=float, help="operating-point FQ [mg/cycle] (default: the FMU's start value)")
    li.add_argument("--cycles", type=int, default=1500,
                    help="excitation cycles, at least 100 (a third is held out; default: %(default)s)")
    li.add_argument("--amplitude-soi", type=float, metavar="CAD",
                    help="excitation amplitude of SOI around the operating point (default: 6 CAD)")
    li.add_argument("--amplitude-fq", type=float, metavar="MG",
                    help="excitation amplitude of FQ (default: 2 mg); a controller built on the model gets the "
                         "input box u0 +- 3 x the amplitudes")
    li.add_argument("--seed", type=int, default=2018, help="excitation seed, an integer >= 0 (default: %(default)s)")
    li.set_defaults(func=_linearize)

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
    _add_step_timeout(r)
    r.set_defaults(func=_run)

    pa = sub.add_parser(
        "paper", help="every scenario with PSSC, DSMC and PSSC+: figures and results/paper/summary.md",
        description="Run fig2, fig3, fig4a, fig4b, fig5a, fig5b with our PSSC, DSMC and PSSC+ FMUs; write the runs, "
                    "one PNG per scenario in the paper's layout (CA50, IMEP, SOI, FQ) and summary.md with our "
                    "metrics beside the paper's claims.")
    pa.add_argument("--plant", help="engine FMU (default: ours)")
    pa.add_argument("--fmus", default=str(build_mod.DEFAULT_OUT), metavar="DIR",
                    help="folder of our RCCIEngine, PSSC, DSMC and PSSCplus FMUs, built there if missing "
                         "(default: %(default)s)")
    pa.add_argument("--out", default="results/paper", help="output folder (default: %(default)s)")
    pa.add_argument("--only", nargs="+", metavar="SCENARIO", help="run only these scenarios")
    pa.add_argument("--cycles", type=int, metavar="N", help="cycles per run (default: each scenario's)")
    pa.add_argument("--order", choices=["gauss-seidel", "jacobi"], help="step order (default: gauss-seidel)")
    pa.add_argument("--preview", type=int, metavar="K", help=PREVIEW_HELP)
    _add_step_timeout(pa)
    pa.set_defaults(func=_paper)

    pl = sub.add_parser("plot", help="overlay result CSVs in the paper's layout (CA50, IMEP, SOI, FQ)",
                        description="Overlay closed-loop result CSVs written by 'run' or 'paper'.")
    pl.add_argument("csv", nargs="+", help="result CSV file(s)")
    pl.add_argument("--out", metavar="PNG", help="output PNG (default: beside the first CSV)")
    pl.add_argument("--labels", nargs="+", help="legend labels, one per CSV (default: folder/file names)")
    pl.add_argument("--title", help="figure title")
    pl.set_defaults(func=_plot)

    rg = sub.add_parser(
        "regress", help="record reference results, or compare exchanged FMUs against them (exit 1 on a deviation)",
        description="--record DIR: run the scenarios with our (or the given) FMUs and store CSV + metadata per "
                    "scenario and controller plus manifest.json. --baseline DIR: rerun them with the exchanged "
                    "FMU(s), each run in its own process, and compare every signal cycle by cycle within "
                    "|y - y_ref| <= abs + rel*|y_ref| (defaults in cosim/tools/regress.py); print a table per run, "
                    "write <report>/report.md and a PNG per failing signal. Exit 0 pass, 1 fail, 2 unusable input.")
    rg.add_argument("--record", metavar="DIR", help="record a baseline into DIR")
    rg.add_argument("--baseline", metavar="DIR", help="compare against the baseline in DIR")
    rg.add_argument("--plant", metavar="FMU", help="(exchanged) engine FMU (default: ours)")
    rg.add_argument("--controller", metavar="FMU", nargs="+",
                    help="(exchanged) controller FMU; with --record one or more (PSSC, DSMC, PSSC+ or paths; "
                         "default: PSSC DSMC)")
    rg.add_argument("--compare-to", metavar="LABEL",
                    help="baseline controller the candidate controller replaces (default: the one of its model name)")
    rg.add_argument("--map", metavar="FILE", help="connection map (TOML) for the exchanged FMU(s)")
    rg.add_argument("--scenarios", nargs="+", metavar="SCENARIO", help="only these scenarios (default: all)")
    rg.add_argument("--tolerance", action="append", metavar="SIGNAL=ABS,REL", default=[],
                    help="tolerance band of a signal, e.g. CA50=0.01,1e-4 (repeatable)")
    rg.add_argument("--ignore", nargs="+", metavar="SIGNAL", help="signals not compared")
    rg.add_argument("--report", metavar="DIR", help="report folder (default: results/regress)")
    rg.add_argument("--cycles", type=int, metavar="N", help="--record: cycles per run (default: each scenario's)")
    rg.add_argument("--order", choices=["gauss-seidel", "jacobi"], help="--record: step order (default: gauss-seidel)")
    rg.add_argument("--fmus", metavar="DIR", help="folder of our FMUs for the side not exchanged, built there if "
                    f"missing (default: {build_mod.DEFAULT_OUT})")
    rg.add_argument("--jobs", type=int, metavar="N", help="runs in parallel (default: CPUs, at most 4)")
    _add_step_timeout(rg)
    rg.set_defaults(func=_regress)

    ca = sub.add_parser(
        "campaign", help="run scenarios x controllers x seeds x parameter grids; statistics per group",
        description="Expand a campaign file (models/campaigns/*.toml; see cosim/tools/campaign.py) into jobs (one "
                    "`run` each), run those not done yet on a local pool of isolated worker processes or on a "
                    "Dask cluster, and write <out>/runs/<job-id>/, campaign.csv, summary.md and PNGs. A failed "
                    "job is recorded and the others go on; rerunning skips completed jobs. Exit 0 if every job "
                    "completed, 1 otherwise, 2 for an unusable campaign file, 130 on Ctrl-C.")
    ca.add_argument("file", help="campaign file (TOML)")
    ca.add_argument("--out", metavar="DIR", help="results folder (default: results/campaigns/<name>)")
    ca.add_argument("--workers", type=int, metavar="N",
                    help="local worker processes (default: the cores, at most 4); with --dask local: Dask workers")
    ca.add_argument("--dask", metavar="ADDRESS", help="run on the Dask scheduler at ADDRESS (tcp://host:8786), or "
                    "'local' for a LocalCluster of --workers processes (needs pip install 'rcci-cosim[dask]')")
    ca.add_argument("--map", metavar="FILE", help="connection map (TOML), instead of the campaign file's `map`")
    ca.add_argument("--fmus", metavar="DIR", help=f"folder of our FMUs, built there if missing "
                    f"(default: {build_mod.DEFAULT_OUT})")
    _add_step_timeout(ca)
    ca.set_defaults(func=_campaign)

    ex = sub.add_parser(
        "export-ssp", help="write the closed loop as an SSP 1.0 file (SystemStructure.ssd + resources/*.fmu)",
        description="Export plant + controller in closed loop as SSP 1.0: components, connectors, connections, "
                    "the scenario's parameters as parameter bindings, the targets as bound start values of the "
                    "controller inputs (SSP 1.0 has no time tables: the targets of one cycle), default experiment "
                    "with step = one engine cycle. Validated against fmpy's SSP schema; runs in fmpy.ssp.")
    ex.add_argument("scenario", nargs="?", help="scenario (default: fig4a)")
    ex.add_argument("--plant", metavar="FMU", help="engine FMU (default: ours)")
    ex.add_argument("--controller", metavar="FMU", help="controller FMU, or PSSC / DSMC / PSSC+ (default: PSSC)")
    ex.add_argument("--out", default="loop.ssp", metavar="SSP", help="output file (default: %(default)s)")
    ex.add_argument("--cycles", type=int, metavar="N", help="cycles of the default experiment (default: the scenario's)")
    ex.add_argument("--target-cycle", type=int, default=1, metavar="K",
                    help="take the (constant) targets of this cycle of the scenario (default: 1)")
    ex.add_argument("--set", action="append", metavar="FMU.NAME=VALUE", default=[],
                    help="parameter override as for run (repeatable)")
    ex.set_defaults(func=_export_ssp)

    from cosim.tools import fuzz

    fz = sub.add_parser(
        "fuzz", help="seeded random FMI 2.0 call sequences against an FMU; exit 1 on a crash, hang or NaN",
        description="Robustness check of any FMI 2.0 co-simulation FMU: legal life cycles with special values, "
                    "odd step sizes, out-of-order calls, unknown value references and wrong types, FMU state at "
                    "odd times, in child processes. Reports per class; saves every failing sequence for "
                    "--replay. Exit 0: no finding; 1: a crash, a hang or a non-finite output after legal "
                    "calls; 2: unusable input.")
    fuzz.add_arguments(fz)
    fz.set_defaults(func=fuzz.command)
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
