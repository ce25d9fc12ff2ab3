"""Soak test: memory of long closed-loop runs, engine FMU + PSSC.

    nice -n 15 python benchmarks/soak.py [--cycles 20000 200000] [--controller PSSC|DSMC] [--fmus DIR]
    nice -n 15 python benchmarks/soak.py --probe [--cycles 1000000] [--trace]
    python benchmarks/soak.py --smoke

Default: ``rcci-cosim run fig2 --cycles N`` (targets held after the last segment) for each N, each in a
fresh process tree, and the maximum resident set size (RSS) of the largest process of that tree
(``ru_maxrss`` of the waited-for children of a small wrapper process): what a user's run takes,
worker and parent together, metrics and printout included. Target: the longest run's peak at most 5 %
above the shortest's.

``--probe``: one in-process ``cosim.loop.master.run`` of the last N, printing the RSS (``/proc/self/statm``)
at 10 %, 50 % and 100 % of the cycle loop and the growth per cycle between 10 % and 100 %. The RSS probe
replaces the master's progress bar (``cosim.loop.master.Progress``), which ``run`` calls once per
completed cycle; nothing else of the run changes. ``--trace`` also runs tracemalloc (Python allocations)
and prints the largest differences between the 10 % and 100 % snapshots: growth in Python objects shows
there, growth in native code (fmpy, pythonfmu's C++) only in the RSS. tracemalloc makes the loop several
times slower; use fewer cycles with it.

``--smoke``: both modes (without tracemalloc) on a few dozen cycles (the test suite runs it so that this script keeps working).
On demand only, not in CI.
"""
from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

from cosim.loop import master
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


WRAPPER = """import resource, subprocess, sys
done = subprocess.run(sys.argv[1:], stdout=subprocess.DEVNULL)
print(done.returncode, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024)
"""


def tree_peak(args: list) -> int:
    """Maximum RSS [bytes] of the largest process of the tree of the command ``args`` (run to its end)."""
    out = subprocess.run([sys.executable, "-c", WRAPPER, *args], capture_output=True, text=True, check=True)
    code, peak = out.stdout.split()
    if code != "0":
        raise RuntimeError(f"{' '.join(args)} ended with exit {code}: {out.stderr.strip()}")
    return int(peak)


def compare(cycles, controller: str, fmus: Path) -> bool:
    """Peak RSS of ``rcci-cosim run`` per cycle count; True if the longest stays within 5 % of the shortest."""
    peaks = {}
    with tempfile.TemporaryDirectory(prefix="rcci_soak_") as tmp:
        for n in cycles:
            t = time.perf_counter()
            peaks[n] = tree_peak([sys.executable, "-m", "cosim", "run", "fig2", "--cycles", str(n), "--plant",
                                  str(fmus / "RCCIEngine.fmu"), "--controller", str(fmus / f"{controller}.fmu"),
                                  "--out", str(Path(tmp) / str(n))])
            print(f"  rcci-cosim run fig2 --cycles {n:>9,}: peak RSS {peaks[n] / 1e6:7.1f} MB "
                  f"(largest process of the tree; {time.perf_counter() - t:,.0f} s)")
    first, last = min(cycles), max(cycles)
    growth = peaks[last] / peaks[first] - 1
    ok = growth <= 0.05
    print(f"  growth {first:,} -> {last:,} cycles: {100 * growth:+.1f} %   target <= 5 %: {'meets' if ok else 'MISSES'}")
    return ok


class Probe:
    """Stands in for master.Progress: samples RSS (and a tracemalloc snapshot) at chosen cycles."""

    enabled, log = True, False  # shown: the master calls update() after every cycle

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


def probe(n: int, controller: str, fmus: Path, trace: bool, out=None) -> None:
    """RSS during one in-process run of ``n`` cycles (and tracemalloc's growth with ``trace``)."""
    with tempfile.TemporaryDirectory(prefix="rcci_soak_") as tmp:
        Probe.trace = trace
        if trace:
            tracemalloc.start(8)
        progress, master.Progress = master.Progress, Probe
        try:
            rss_start = rss()
            result = master.run(fmus / "RCCIEngine.fmu", fmus / f"{controller}.fmu", load_scenario("fig2"),
                                Path(out) if out else Path(tmp), cycles=n, progress=False)
        finally:
            master.Progress = progress
        loop_max = max_rss()
    print(f"soak: RCCIEngine + {controller}, fig2, {n:,} cycles, {n / result.loop_seconds:,.0f} cycles/s, "
          f"loop {result.loop_seconds:,.0f} s")
    print(f"  RSS before instantiation        {rss_start / 1e6:9.1f} MB")
    (k1, (r1, _)), *_, (kn, (rn, _)) = sorted(Probe.marks.items())
    for k, (r, t) in sorted(Probe.marks.items()):
        print(f"  RSS at cycle {k:>9,} ({100 * k // n:3d} %) {r / 1e6:9.1f} MB   (t = {t:,.0f} s)")
    growth = (rn - r1) / (kn - k1)
    print(f"  growth 10 % -> 100 %            {(rn - r1) / 1e6:9.2f} MB = {100 * (rn - r1) / r1:.2f} % "
          f"= {growth:.3f} bytes/cycle   target < 5 %: {'meets' if rn - r1 < 0.05 * r1 else 'MISSES'}")
    print(f"  max RSS of the process          {loop_max / 1e6:9.1f} MB (metrics computed while streaming)")
    if trace:
        first, last = Probe.snapshots[k1], Probe.snapshots[kn]
        tracemalloc.stop()
        print("  tracemalloc, largest growth 10 % -> 100 % (Python allocations):")
        for stat in last.compare_to(first, "lineno")[:8]:
            print(f"    {stat}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cycles", type=int, nargs="+", default=[20_000, 200_000],
                    help="cycle counts compared (--probe: the last one)")
    ap.add_argument("--controller", default="PSSC", choices=["PSSC", "DSMC"])
    ap.add_argument("--fmus", help=f"folder with RCCIEngine.fmu and the controller FMU (default {DEFAULT_OUT}, "
                                   "built if missing)")
    ap.add_argument("--probe", action="store_true", help="RSS during one in-process run instead")
    ap.add_argument("--out", help="--probe: result folder (default: a temporary folder, removed at the end)")
    ap.add_argument("--trace", action="store_true", help="--probe with tracemalloc: top Python allocation growth")
    ap.add_argument("--smoke", action="store_true", help="both modes on a few dozen cycles (a check that this script works, no figures)")
    args = ap.parse_args(argv)
    if min(args.cycles) < 10:
        ap.error("--cycles must be >= 10")
    fmus = Path(args.fmus) if args.fmus else DEFAULT_OUT
    missing = [n for n in ("RCCIEngine", args.controller) if not (fmus / f"{n}.fmu").is_file()]
    if missing:
        build(missing, fmus)
    if args.smoke:
        compare([20, 40], args.controller, fmus)
        probe(30, args.controller, fmus, trace=False)
        return 0
    if args.probe:
        probe(args.cycles[-1], args.controller, fmus, args.trace, args.out)
        return 0
    print(f"soak: RCCIEngine + {args.controller}, fig2, peak memory per run length")
    return 0 if compare(args.cycles, args.controller, fmus) else 1


if __name__ == "__main__":
    exit_process(main())
