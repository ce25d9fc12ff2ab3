"""Campaign throughput: jobs/s with 1 and 2 local workers and with ``--dask local`` (2 workers).

    python benchmarks/campaign.py [--seeds 10] [--cycles 100] [--fmus DIR]
    python benchmarks/campaign.py --smoke     # two jobs per local executor, 10 cycles (a check, no figures)

The same jobs (fig5a, fig5b x PSSC, DSMC x SEEDS seeds, CYCLES cycles each) run
in one invocation, each executor into a fresh folder, so nothing is skipped.
Reported per executor: wall time, jobs/s, and the speed-up over one local
worker. Per-job times are means (the PSSC's jobs take about four times the
DSMC's, so a median would jump between the two). The per-job overhead is split into

* the co-simulation itself: the master's own wall time per job (``seconds``
  of the run's metadata JSON: FMU instantiation, initialization, the cycles);
* the rest of a job's time in a worker (wall time of the job in the runner's
  record minus the co-simulation): handing the job over, reading results;
* the first job of a new worker against the later ones (1-worker run, where
  the jobs run in their order): the worker's start, imports and the first
  load of the FMUs, paid once per worker;
* a fresh process: ``python -m cosim run`` of one job as a new process (wall
  time of the command minus its co-simulation time) = interpreter start,
  imports and the first FMU load, which a reusing worker pays once, not per job.

``--kinds FILE`` (default models/campaigns/fig5_seeds.toml, its 400 jobs) runs that campaign file instead,
twice on 2 local workers: with our native FMUs and with the pythonfmu ones (``RCCI_FMUS``, see
:func:`cosim.tools.build.fmu_kind`; the FMUs are built into ``--fmus`` if missing), and reports the wall time
and jobs/s of each and their ratio; ``--seeds N`` keeps its first N seeds.

Measured on this machine in this run; on a shared machine the numbers move
with the load of other processes.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from cosim.tools import campaign
from cosim.tools.build import FMUS_ENV

FIG5_SEEDS = Path(__file__).resolve().parents[1] / "models" / "campaigns" / "fig5_seeds.toml"


def _campaign_file(folder: Path, seeds: int, cycles: int, scenarios=("fig5a", "fig5b"),
                   controllers=("PSSC", "DSMC")) -> Path:
    p = folder / "bench.toml"
    p.write_text(f'name = "bench"\nscenarios = {list(scenarios)!r}\ncontrollers = {list(controllers)!r}\n'
                 f'seeds = {{ from = 1, count = {seeds} }}\ncycles = {cycles}\n'.replace("'", '"'))
    return p


def _cosim_seconds(out: Path, jobs) -> list:
    secs = []
    for j in jobs:
        csv = campaign.job_csv(out, j)
        if csv is not None:
            secs.append(json.loads(csv.with_suffix(".json").read_text())["seconds"])
    return secs


def _job_seconds(out: Path, jobs) -> list:
    return [r["wall_s"] for r in (campaign.read_result(out, j) for j in jobs) if r and r.get("wall_s") is not None]


def fmu_kinds(path: Path, seeds, fmus, tmp: Path) -> int:
    """The campaign ``path`` with the native FMUs, then the pythonfmu ones, on 2 local workers; the table."""
    rows = []
    before = os.environ.get(FMUS_ENV)
    try:
        for kind in ("native", "python"):
            os.environ[FMUS_ENV] = kind
            camp = campaign.load_campaign(path)
            camp.seeds = camp.seeds[:seeds] if seeds else camp.seeds
            n = len(campaign.expand(camp, fmus))  # builds what is missing, outside the timing
            with open(tmp / f"{kind}.log", "w") as log:
                t = time.perf_counter()
                code = campaign.run_campaign(path, tmp / kind, workers=2, figures=False, fmus_dir=fmus, stream=log,
                                             seeds=seeds)
                wall = time.perf_counter() - t
            if code != 0:
                print(f"{kind} FMUs: exit {code}; see {tmp / kind}.log")
                return 1
            rows.append((kind, n, wall))
    finally:
        os.environ.pop(FMUS_ENV, None) if before is None else os.environ.__setitem__(FMUS_ENV, before)
    print(f"\n{path.name} ({rows[0][1]} jobs), 2 local workers\n")
    print("| FMUs | jobs | wall [s] | jobs/s |\n|---|---|---|---|")
    for kind, n, wall in rows:
        print(f"| {kind} | {n} | {wall:.1f} | {n / wall:.2f} |")
    print(f"\nnative / Python jobs/s: {rows[1][2] / rows[0][2]:.2f}")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, help="seeds per scenario and controller (default 10; with --kinds: all of "
                                              "the file's)")
    ap.add_argument("--kinds", nargs="?", const=str(FIG5_SEEDS), metavar="FILE",
                    help="a campaign file with the native and the pythonfmu FMUs (default: "
                         "models/campaigns/fig5_seeds.toml)")
    ap.add_argument("--cycles", type=int, default=100)
    ap.add_argument("--fmus", type=Path, help="folder of our FMUs (default models/fmu/, built if missing)")
    ap.add_argument("--smoke", action="store_true", help="fig5a x DSMC x 2 seeds, 10 cycles, local executors, one fresh process: "
                                                         "a check that this script works, no figures")
    args = ap.parse_args(argv)
    if args.kinds:
        with tempfile.TemporaryDirectory(prefix="rcci-bench-campaign-") as tmp:
            return fmu_kinds(Path(args.kinds), 1 if args.smoke else args.seeds, args.fmus, Path(tmp))
    grid = (("fig5a",), ("DSMC",)) if args.smoke else (("fig5a", "fig5b"), ("PSSC", "DSMC"))
    args.seeds = args.seeds or 10
    if args.smoke:
        args.seeds, args.cycles = 2, 10  # the first job of a worker is compared with a later one
    with tempfile.TemporaryDirectory(prefix="rcci-bench-campaign-") as tmp:
        tmp = Path(tmp)
        path = _campaign_file(tmp, args.seeds, args.cycles, *grid)
        jobs = campaign.expand(campaign.load_campaign(path), args.fmus)
        print(f"{len(jobs)} jobs ({', '.join(grid[0])} x {', '.join(grid[1])} x {args.seeds} seeds), "
              f"{args.cycles} cycles each")
        rows = []
        executors = (("local, 1 worker", {"workers": 1}), ("local, 2 workers", {"workers": 2}),
                     ("dask local, 2 workers", {"workers": 2, "dask": "local"}))
        for label, kw in executors[:2] if args.smoke else executors:  # smoke: no Dask cluster start (10 s)
            out = tmp / label.replace(" ", "_").replace(",", "")
            with open(out.with_suffix(".log"), "w") as log:
                t = time.perf_counter()
                code = campaign.run_campaign(path, out, figures=False, fmus_dir=args.fmus, stream=log, **kw)
                wall = time.perf_counter() - t
            if code != 0:
                print(f"{label}: exit {code}; see {out.with_suffix('.log')}")
                return 1
            cos, job = _cosim_seconds(out, jobs), _job_seconds(out, jobs)
            rows.append((label, wall, len(jobs) / wall, statistics.mean(cos), statistics.mean(job)))
            if len(rows) == 1:  # one worker runs the jobs in their order: the first one loads the FMUs
                same = [i for i, j in enumerate(jobs[1:], 1) if (j.scenario, j.controller) == (jobs[0].scenario,
                                                                                               jobs[0].controller)]
                first = (job[0], cos[0], statistics.mean(job[i] for i in same), statistics.mean(cos[i] for i in same))
        # one job as a fresh process, as `rcci-cosim run` would be
        fresh = []
        for j in jobs[:1 if args.smoke else 3]:
            out = tmp / "fresh" / j.id
            t = time.perf_counter()
            subprocess.run([sys.executable, "-m", "cosim"] + j.run_args(out), check=True, capture_output=True)
            wall = time.perf_counter() - t
            fresh.append(wall - json.loads(next(out.glob("*.json")).read_text())["seconds"])
    base = rows[0][2]
    print(f"\n| executor | wall [s] | jobs/s | speed-up vs 1 worker | co-simulation per job [s] (mean) | "
          f"job in worker [s] (mean) | overhead per job in worker [s] |")
    print("|---|---|---|---|---|---|---|")
    for label, wall, rate, cos, job in rows:
        print(f"| {label} | {wall:.1f} | {rate:.2f} | {rate / base:.2f}x | {cos:.3f} | {job:.3f} | {job - cos:.3f} |")
    if len(rows) > 2:
        local2, dask2 = rows[1][2], rows[2][2]
        print(f"\nDask overhead over the local pool (2 workers): {1 / dask2 - 1 / local2:+.3f} s per job "
              f"({(local2 / dask2 - 1) * 100:+.0f} % wall time), including the cluster's start.")
    print(f"First job of a new worker (1-worker run): {first[0]:.2f} s in the worker, of which {first[1]:.2f} s "
          f"co-simulation; the later jobs of that scenario and controller {first[2]:.3f} s and {first[3]:.3f} s (means): "
          f"the worker's start, imports and the first FMU load cost {first[0] - first[2]:.2f} s once per worker.")
    print(f"A fresh process per job (`python -m cosim run`): {statistics.median(fresh):.2f} s of process start, "
          f"imports and FMU load on top of the co-simulation (median of {len(fresh)}).")
    return 0


if __name__ == "__main__":
    from cosim.fmi.fmu_io import exit_process

    exit_process(main())
