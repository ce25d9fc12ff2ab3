"""Soak test: memory of a long closed-loop run, engine FMU + PSSC through the master.

    nice -n 15 python benchmarks/soak.py [--cycles 1000000] [--controller PSSC|DSMC] [--fmus DIR]
                                         [--out DIR] [--trace]

Runs ``cosim.loop.master.run`` on scenario fig2 (targets held after its last
segment), default settings, and prints the resident set size (RSS, from
``/proc/self/statm``) at 10 %, 50 % and 100 % of the cycle loop, the growth
per cycle between 10 % and 100 %, then the maximum RSS of the process after
``cosim.loop.metrics.compute`` has read the result CSV back (what ``rcci-cosim run``
does after the loop). Target: RSS growth between 10 % and 100 % < 5 %.

``--trace`` also runs tracemalloc (Python allocations) and prints the largest
differences between the 10 % and 100 % snapshots: growth in Python objects
shows there, growth in native code (fmpy, pythonfmu's C++) only in the RSS.
tracemalloc makes the loop several times slower; use fewer cycles with it.

The RSS probe replaces the master's progress bar (``cosim.loop.master.Progress``),
which ``run`` calls once per completed cycle; nothing else of the run changes.
On demand only, not in CI (1,000,000 cycles took 14 minutes here, at 1,210 cycles/s).
"""
from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

from cosim.loop import master, metrics
from cosim.tools.build import DEFAULT_OUT, build
from cosim.fmi.fmu_io import exit_process
from cosim.loop.scenario import load_scenario

_PAGE = os.sysconf("SC_PAGE_SIZE")


def rss() -> int:
    """Current resident set size [bytes]."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * _PAGE


def max_rss() -> int:
    """Maximum resident set size of this process so far [bytes] (Linux: ru_maxrss in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


class Probe:
    """Stands in for master.Progress: samples RSS (and a tracemalloc snapshot) at chosen cycles."""

    marks: dict = {}
    snapshots: dict = {}
    trace = False

    def __init__(self, total, *args, **kwargs):
        Probe.marks = {max(1, total // 10): None, max(1, total // 2): None, total: None}
        Probe.snapshots = {}
        self.start = time.perf_counter()

    def update(self, k: int) -> None:
        if k in Probe.marks:
            Probe.marks[k] = (rss(), time.perf_counter() - self.start)
            if Probe.trace:
                Probe.snapshots[k] = tracemalloc.take_snapshot()

    def close(self) -> None:
        pass


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cycles", type=int, default=1_000_000)
    ap.add_argument("--controller", default="PSSC", choices=["PSSC", "DSMC"])
    ap.add_argument("--fmus", help=f"folder with RCCIEngine.fmu and the controller FMU (default {DEFAULT_OUT}, "
                                   "built if missing)")
    ap.add_argument("--out", help="result folder (default: a temporary folder, removed at the end)")
    ap.add_argument("--trace", action="store_true", help="tracemalloc: top Python allocation growth 10 %% -> 100 %%")
    args = ap.parse_args(argv)
    if args.cycles < 10:
        ap.error("--cycles must be >= 10")
    fmus = Path(args.fmus) if args.fmus else DEFAULT_OUT
    missing = [n for n in ("RCCIEngine", args.controller) if not (fmus / f"{n}.fmu").is_file()]
    if missing:
        build(missing, fmus)
    with tempfile.TemporaryDirectory(prefix="rcci_soak_") as tmp:
        out = Path(args.out) if args.out else Path(tmp)
        Probe.trace = args.trace
        if args.trace:
            tracemalloc.start(8)
        master.Progress = Probe
        rss_start = rss()
        result = master.run(fmus / "RCCIEngine.fmu", fmus / f"{args.controller}.fmu", load_scenario("fig2"), out,
                            cycles=args.cycles, progress=False)
        loop_max = max_rss()
        t_metrics = time.perf_counter()
        metrics.compute(result.csv)
        t_metrics = time.perf_counter() - t_metrics
        csv_bytes = result.csv.stat().st_size
    n = args.cycles
    print(f"soak: RCCIEngine + {args.controller}, fig2, {n:,} cycles, {n / result.loop_seconds:,.0f} cycles/s, "
          f"loop {result.loop_seconds:,.0f} s")
    print(f"  RSS before instantiation        {rss_start / 1e6:9.1f} MB")
    (k1, (r1, _)), *_, (kn, (rn, _)) = sorted(Probe.marks.items())
    for k, (r, t) in sorted(Probe.marks.items()):
        print(f"  RSS at cycle {k:>9,} ({100 * k // n:3d} %) {r / 1e6:9.1f} MB   (t = {t:,.0f} s)")
    growth = (rn - r1) / (kn - k1)
    print(f"  growth 10 % -> 100 %            {(rn - r1) / 1e6:9.2f} MB = {100 * (rn - r1) / r1:.2f} % "
          f"= {growth:.3f} bytes/cycle   target < 5 %: {'meets' if rn - r1 < 0.05 * r1 else 'MISSES'}")
    print(f"  max RSS after the loop          {loop_max / 1e6:9.1f} MB")
    print(f"  max RSS after metrics.compute   {max_rss() / 1e6:9.1f} MB   (reads the {csv_bytes / 1e6:,.0f} MB CSV "
          f"back in {t_metrics:.1f} s; {(max_rss() - loop_max) / n:,.0f} bytes/cycle above the loop)")
    if args.trace:
        first, last = Probe.snapshots[k1], Probe.snapshots[kn]
        print("  tracemalloc, largest growth 10 % -> 100 % (Python allocations):")
        for stat in last.compare_to(first, "lineno")[:8]:
            print(f"    {stat}")
    return 0


if __name__ == "__main__":
    exit_process(main())
