"""Closed-loop cycles per second: through the FMUs (the master) vs. the Python classes directly, and the native
engine with the native controller through the same master.

    python benchmarks/closed_loop.py [--cycles 3000] [--repeats 3] [--jobs 6] [--controller PSSC|DSMC] [--fmus DIR]
    python benchmarks/closed_loop.py --smoke     # every path on a few cycles (a check, no figures)

Measured in this one run, on this machine, on scenario fig2 (targets held
after its last segment). FMU path: :func:`cosim.loop.master.run` (Gauss-Seidel,
pre-resolved value references, every row streamed and flushed to the CSV),
loop time only (instantiation and the controller's terminal-set computation
excluded). Direct path: the same loop calling ``RCCIEngineModel.step`` and
``CycleController.step`` with the controller parameters and the targets the master's plan gives the
controller FMU (:func:`cosim.loop.plan.make_plan`: e.g. ``preview`` = N and the preview targets of each
cycle), once without output and once writing the same CSV
rows with the same writer and computing the same metrics while they stream
(:class:`cosim.loop.metrics.MetricsStream`), as the master does. Isolated path: the same job through
:func:`cosim.runtime.jobs.run_job`, i.e. in a fresh supervised worker process
(:mod:`cosim.runtime.isolation`) with the heartbeat in shared memory; its loop time is
measured in the worker, its wall time from the parent (process start,
imports and FMU loading included). Reported: medians over repeats (FMU/direct also in the loops' CPU time,
``RunResult.loop_cpu_seconds`` against the direct loop's ``time.process_time``), and the
cost of the heartbeat stores of one cycle (timeit). Per-job overhead: --jobs jobs
of 100 cycles on one reused worker (:func:`cosim.runtime.jobs.run_jobs`) against a
fresh worker for each (:func:`cosim.runtime.jobs.run_job`). Targets: the FMU path at
most 1.3x the direct path (same rows) and over 1,000 cycles per second; the isolated loop
at most 10 % slower than the in-process loop and never below 1,000 cycles/s.

Native path: the native RCCIEngine and the native controller (FMI 2.0, ``<fmus>/native/``, built for this
platform if missing) through :func:`cosim.loop.master.run`, the same loop and rows as the FMU path, over
``--native-cycles`` cycles (default 10 x ``--cycles``: a run of the default length lasts a few
milliseconds); reported with its CPU time per cycle (the process's, which other jobs on a shared machine
move less than the wall time) and beside the Python FMUs' loop. Target: at least 20,000 cycles/s
(stretch 50,000).
"""
from __future__ import annotations

import argparse
import csv
import math
import statistics
import sys
import tempfile
import time
import timeit
from pathlib import Path

from cosim.fmi import heartbeat
from cosim.tools import native_build
from cosim.tools.build import build
from cosim.runtime.jobs import JobSpec, run_job, run_jobs
from cosim.loop.master import _Rows, run
from cosim.loop.plan import make_plan
from cosim.loop.metrics import MetricsStream
from cosim.loop.scenario import load_scenario
from fmu_controller.controller import CycleController
from fmu_controller.controller_variables import default_settings
from fmu_controller.linear_model import LinearModel
from fmu_plant.engine import OperatingConditions, RCCIEngineModel, Variability

MODEL_FILE = Path(__file__).resolve().parents[1] / "fmu_controller" / "data" / "rcci_linear.json"

COLUMNS = ["cycle", "CA50_ref", "IMEP_ref", "CA50_adm", "IMEP_adm", "CA50", "IMEP", "SOI", "FQ", "T_soc_est",
           "P_soc_est", "T_soc", "P_soc", "SOC", "status", "misfire"]


def direct(plan, law: str, csv=None) -> tuple:
    """Seconds of the loop on the Python classes (setup excluded), wall and CPU (``time.process_time``): the master's loop of ``plan`` (the same
    controller parameters, e.g. the ``preview`` the master sets, the same targets and preview targets)."""
    model = LinearModel.from_json(MODEL_FILE)
    params = {k: v for k, v in plan.controller_parameters.items() if k != "N_e"}   # N_e: the FMU's clock
    ctl = CycleController(model, default_settings(model, params), law=law)
    eng = RCCIEngineModel(OperatingConditions(), Variability(seed=plan.scenario.seed or 0))
    cycles, n_pv = plan.cycles, plan.preview_cycles
    r_ca, r_im = plan.targets["CA50"], plan.targets["IMEP"]
    out = ctl.initial_output()
    eng.reset(out.SOI, out.FQ)
    rows = _Rows(csv, COLUMNS) if csv else None
    stream = MetricsStream(COLUMNS, {"SOI_min": ctl.settings.SOI_min, "SOI_max": ctl.settings.SOI_max,
                                     "FQ_min": ctl.settings.FQ_min, "FQ_max": ctl.settings.FQ_max})
    timing = _Rows(Path(str(csv) + ".timing"), ["cycle", "solve_time"]) if csv else None
    t0, cpu0 = time.perf_counter(), time.process_time()
    for k in range(1, cycles + 1):
        y = eng.step(out.SOI, out.FQ)
        nxt = ctl.step(y.CA50, y.IMEP, r_ca[k], r_im[k], r_ca[k + 1:k + 1 + n_pv], r_im[k + 1:k + 1 + n_pv])
        if rows is not None:
            row = [k, r_ca[k - 1], r_im[k - 1], out.CA50_adm, out.IMEP_adm, y.CA50, y.IMEP, out.SOI, out.FQ,
                   out.T_soc_est, out.P_soc_est, y.T_soc, y.P_soc, y.SOC, int(out.status), int(y.misfire)]
            rows.write_seq(k * 0.12, row)
            stream.row(row)
            timing.write_seq(k * 0.12, (k, out.solve_time))
            stream.solve_time(out.solve_time)
        out = nxt
    dt, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    if rows is not None:
        stream.result(csv, {})  # after the loop, as in the master
        rows.close()
        timing.close()
    return dt, cpu


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cycles", type=int, default=3000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--controller", default="PSSC", choices=["PSSC", "DSMC"])
    ap.add_argument("--jobs", type=int, default=6, help="jobs of the per-job overhead (one reused worker vs fresh ones)")
    ap.add_argument("--native-cycles", type=int, help="cycles of the native loop (default: 10 x --cycles)")
    ap.add_argument("--fmus", help="folder with RCCIEngine.fmu and the controller FMU, and native/ with their native "
                                   "ones (default: build into a temp folder; missing native ones are built)")
    ap.add_argument("--smoke", action="store_true", help="30 cycles, 1 repeat, 1 job of 20 cycles: a check that "
                                                         "this script works, no figures")
    args = ap.parse_args(argv)
    if args.smoke:
        args.cycles, args.repeats, args.jobs = 30, 1, 1
    args.native_cycles = args.native_cycles or 10 * args.cycles
    with tempfile.TemporaryDirectory(prefix="rcci_bench_") as tmp:  # the FMUs built here serve every part
        tmp = Path(tmp)
        fmus = Path(args.fmus) if args.fmus else tmp / "fmu"
        if not args.fmus:
            build(["RCCIEngine", args.controller], fmus)
        for name in ("RCCIEngine", args.controller):
            path = native_build.native_paths(fmus / "native", name)["2"]
            if not path.is_file():
                native_build.build_native(name, "2", path, targets=("linux",), echo=lambda _: None)
        status = measure(args, fmus, tmp, 20 if args.smoke else 100)
        return status or native_loop(args, fmus, tmp)


def measure(args, fmus: Path, tmp: Path, job_cycles: int) -> int:
    """The measurements and the report (module docstring); FMUs in ``fmus``, scratch files in ``tmp``."""
    sc = load_scenario("fig2")
    plant, ctrl = fmus / "RCCIEngine.fmu", fmus / f"{args.controller}.fmu"
    plan = make_plan(plant, ctrl, sc, cycles=args.cycles)   # what run() resolves: the direct path does the same
    fmu_t, direct_t, direct_csv_t, iso_t, wall_t, iso_wall_t, fmu_cpu, direct_cpu = [], [], [], [], [], [], [], []
    for i in range(args.repeats):
        r = run(plant, ctrl, sc, tmp / f"fmu{i}", cycles=args.cycles, progress=False)
        fmu_t.append(r.loop_seconds)
        fmu_cpu.append(r.loop_cpu_seconds)
        wall_t.append(r.seconds)
        job = run_job(JobSpec(str(sc.path), str(plant), str(ctrl), str(tmp / f"iso{i}"), cycles=args.cycles,
                              progress=False))
        if not job.ok:
            print(f"isolated run failed: {job.error}", file=sys.stderr)
            return 1
        iso_t.append(job.run["loop_seconds"])
        iso_wall_t.append(job.wall_seconds)
        direct_t.append(direct(plan, args.controller.lower())[0])
        wall, cpu = direct(plan, args.controller.lower(), tmp / f"direct{i}.csv")
        direct_csv_t.append(wall)
        direct_cpu.append(cpu)
    n = args.cycles
    dev = max_difference(r.csv, tmp / f"direct{args.repeats - 1}.csv")
    print(f"same work: the direct path's rows against the FMU path's, max |difference| {dev:.1e}")
    if not dev <= 1e-9:
        print("the direct path does not compute what the FMU path does: no ratio", file=sys.stderr)
        return 1
    f, d, dc = (statistics.median(x) for x in (fmu_t, direct_t, direct_csv_t))
    print(f"closed loop RCCIEngine + {args.controller}, {n} cycles x {args.repeats} repeats (medians)")
    print(f"  through the FMUs (master, CSV streamed)    {n / f:8,.0f} cycles/s  {f / n * 1e6:6.1f} us/cycle")
    print(f"  Python classes directly, same CSV rows     {n / dc:8,.0f} cycles/s  {dc / n * 1e6:6.1f} us/cycle"
          f"   FMU/direct {f / dc:.2f} (per repeat: {', '.join(f'{a / b:.2f}' for a, b in zip(fmu_t, direct_csv_t))})")
    print(f"  Python classes directly, no output         {n / d:8,.0f} cycles/s  {d / n * 1e6:6.1f} us/cycle"
          f"   FMU/direct {f / d:.2f}")
    fc, dcc = statistics.median(fmu_cpu), statistics.median(direct_cpu)
    print(f"  in CPU time (the loop's, this process): through the FMUs {fc / n * 1e6:6.1f} us/cycle, directly with "
          f"the same rows {dcc / n * 1e6:6.1f} us/cycle   FMU/direct {fc / dcc:.2f} "
          f"(per repeat: {', '.join(f'{a / b:.2f}' for a, b in zip(fmu_cpu, direct_cpu))})")
    ok = f / dc <= 1.3 and n / f > 1000
    print(f"target: FMU path <= 1.3x direct (same rows) and > 1,000 cycles/s: {'meets' if ok else 'MISSES'}")
    iso, wall, iso_wall = (statistics.median(x) for x in (iso_t, wall_t, iso_wall_t))
    print(f"  isolated worker (cosim.runtime.jobs.run_job), loop  {n / iso:8,.0f} cycles/s  {iso / n * 1e6:6.1f} us/cycle"
          f"   isolated/in-process {iso / f:.3f}")
    print(f"  whole run, wall: in this process {wall:.2f} s, isolated {iso_wall:.2f} s "
          f"(+{iso_wall - wall:.2f} s: worker start, imports, FMU loading)")
    beat = heartbeat.Heartbeat()
    per_call = min(timeit.repeat("b.where = 5; b.seq += 1; b.seq += 1", globals={"b": beat}, number=100_000,
                                 repeat=5)) / 100_000
    calls = 6  # set, doStep, get per FMU and cycle
    print(f"  heartbeat: {per_call * 1e9:.0f} ns per FMI call, {calls} calls + 3 stores per cycle "
          f"~ {(calls + 1.5) * per_call * 1e6:.2f} us/cycle")
    ok = iso / f <= 1.10 and n / iso >= 1000
    print(f"target: isolated loop <= 1.10x in-process and >= 1,000 cycles/s: {'meets' if ok else 'MISSES'}")
    return job_overhead(sc, plant, ctrl, tmp / "jobs", args.jobs, job_cycles)


def max_difference(a: Path, b: Path) -> float:
    """Largest absolute difference between the values of the columns two result CSVs share (NaN: none equal)."""
    def columns(path):
        with open(path, newline="") as fh:
            rows = list(csv.reader(fh))
        return {name: [float(v) for v in col] for name, *col in zip(*rows)}
    ca, cb = columns(a), columns(b)
    shared = [name for name in ca if name in cb and name != "time"]
    if not shared or len(ca[shared[0]]) != len(cb[shared[0]]):
        return math.nan
    return max((abs(x - y) if x != y else 0.0 for name in shared for x, y in zip(ca[name], cb[name])),
               default=0.0)


def native_loop(args, fmus: Path, tmp: Path) -> int:
    """The native engine and controller through the master, beside the Python FMUs' loop (module docstring)."""
    sc = load_scenario("fig2")
    paths = {kind: (folder / "RCCIEngine.fmu", folder / f"{args.controller}.fmu")
             for kind, folder in (("python", fmus), ("native", fmus / "native"))}
    loop, cpu = {"python": [], "native": []}, []
    n = {"python": args.cycles, "native": args.native_cycles}
    for i in range(args.repeats):
        for kind, (plant, ctrl) in paths.items():
            start = time.process_time()
            r = run(plant, ctrl, sc, tmp / f"{kind}{i}", cycles=n[kind], progress=False)
            loop[kind].append(r.loop_seconds)
            if kind == "native":
                cpu.append(time.process_time() - start)
    py, nat, c = statistics.median(loop["python"]), statistics.median(loop["native"]), statistics.median(cpu)
    rate = n["native"] / nat
    print(f"  native RCCIEngine + native {args.controller} (master)  {rate:8,.0f} cycles/s  "
          f"{nat / n['native'] * 1e6:6.1f} us/cycle   {n['native']} cycles; CPU of the whole run "
          f"{c / n['native'] * 1e6:.1f} us/cycle")
    print(f"  the Python FMUs' loop (same master)        {n['python'] / py:8,.0f} cycles/s  "
          f"{py / n['python'] * 1e6:6.1f} us/cycle   native/Python speed-up {py / n['python'] / (nat / n['native']):.1f}x")
    verdict = "meets" if rate >= 20_000 else "MISSES"
    print(f"target: native loop >= 20,000 cycles/s (stretch 50,000): {verdict}"
          f"{', stretch met' if rate >= 50_000 else ''}")
    return 0


def job_overhead(sc, plant: Path, ctrl: Path, out: Path, n_jobs: int, cycles: int) -> int:
    """Per-job overhead: ``n_jobs`` jobs on one reused worker against a fresh worker each."""
    specs = [JobSpec(str(sc.path), str(plant), str(ctrl), str(out / f"j{i}"), cycles=cycles, progress=False)
             for i in range(n_jobs)]
    t = time.perf_counter()
    reused = run_jobs(specs, workers=1)
    t_reused = time.perf_counter() - t
    t = time.perf_counter()
    fresh = [run_job(s) for s in specs]
    t_fresh = time.perf_counter() - t
    failed = [r for r in reused + fresh if not r.ok]
    if failed:
        print(f"{len(failed)} job(s) failed, the first: {failed[0].status}: {failed[0].error}", file=sys.stderr)
        return 1
    loop = statistics.median(r.run["seconds"] for r in reused)
    print(f"  {n_jobs} job(s) of {cycles} cycles: one reused worker {t_reused:.2f} s "
          f"({len({r.worker for r in reused})} process), a fresh worker each {t_fresh:.2f} s "
          f"({len({r.worker for r in fresh})} processes): {(t_fresh - t_reused) / max(1, n_jobs - 1):.2f} s per "
          f"worker start; a job's own run (instantiation included) {loop:.2f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
