"""Cost per engine cycle of the plant: Python model vs. through the FMU.

    python benchmarks/plant.py [--cycles 3000] [--fmu models/fmu/RCCIEngine.fmu]

Everything is measured in this one run, on this machine. Reported are the
median over repeats of: the plain Python model (`RCCIEngineModel.step`), the
FMU stepped one cycle at a time with inputs set and outputs read every cycle
(what a master does), the FMU with 10-cycle steps (doStep only), and the bare
FMI round trip, a zero-length doStep plus set/get with no cycle computed, as
the baseline of the fmpy/pythonfmu overhead. Target: under 1 ms per cycle
through the FMU.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from cosim.tools.build import build
from cosim.fmi.fmu_io import FMUInstance
from fmu_plant.engine import FQ0, SOI0, RCCIEngineModel

OUTPUTS = ["CA50", "IMEP", "T_soc", "P_soc", "SOC", "misfire", "cycle"]


def per_cycle(fn, cycles: int, repeats: int) -> float:
    """Median seconds per cycle of ``fn(cycles)`` over ``repeats`` runs."""
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(cycles)
        samples.append((time.perf_counter() - t0) / cycles)
    return statistics.median(samples)


def inputs(cycles: int):
    rng = np.random.default_rng(0)
    return np.column_stack([SOI0 + rng.uniform(-10, 10, cycles), FQ0 + rng.uniform(-3, 3, cycles)])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cycles", type=int, default=3000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--fmu", help="engine FMU (default: build ours into a temp folder)")
    args = ap.parse_args(argv)
    n = args.cycles
    u = inputs(n)
    tmp = tempfile.TemporaryDirectory()
    fmu_path = Path(args.fmu) if args.fmu else build(["RCCIEngine"], Path(tmp.name))[0]

    model = RCCIEngineModel()

    def python_model(cycles):
        for soi, fq in u[:cycles]:
            model.step(soi, fq)

    with FMUInstance(fmu_path, logging_on=False) as fmu:
        fmu.initialize()
        h = 0.12
        clock = {"k": 0}

        def fmu_cycle(cycles):
            for soi, fq in u[:cycles]:
                fmu.set({"SOI": soi, "FQ": fq})
                fmu.do_step(clock["k"] * h, h)
                clock["k"] += 1
                fmu.get(OUTPUTS)

        def fmu_ten(cycles):
            for _ in range(cycles // 10):
                fmu.do_step(clock["k"] * h, 10 * h)
                clock["k"] += 10

        def fmi_round_trip(cycles):
            for soi, fq in u[:cycles]:
                fmu.set({"SOI": soi, "FQ": fq})
                fmu.do_step(clock["k"] * h, 0.0)
                fmu.get(OUTPUTS)

        t_py = per_cycle(python_model, n, args.repeats)
        t_fmu = per_cycle(fmu_cycle, n, args.repeats)
        t_ten = per_cycle(fmu_ten, n, args.repeats)
        t_fmi = per_cycle(fmi_round_trip, n, args.repeats)

    print(f"plant cost per engine cycle ({n} cycles x {args.repeats} repeats, medians), {sys.platform}")
    print(f"  Python model (RCCIEngineModel.step)           {t_py * 1e6:8.1f} us")
    print(f"  FMU, 1 cycle per doStep, set + get each cycle {t_fmu * 1e6:8.1f} us   ratio to Python {t_fmu / t_py:5.2f}")
    print(f"  FMU, 10 cycles per doStep                     {t_ten * 1e6:8.1f} us   ratio to Python {t_ten / t_py:5.2f}")
    print(f"  baseline: FMI round trip, no cycle computed   {t_fmi * 1e6:8.1f} us")
    verdict = "meets" if t_fmu < 1e-3 else "MISSES"
    print(f"target < 1000 us per cycle through the FMU: {verdict} ({t_fmu * 1e6:.0f} us)")
    tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
