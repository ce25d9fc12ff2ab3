"""Cost per engine cycle of the plant: Python model vs. through the FMU, pythonfmu and native (C).

    python benchmarks/plant.py [--cycles 3000] [--fmu models/fmu/RCCIEngine.fmu] [--native FMU]
    python benchmarks/plant.py --smoke     # every path on a few cycles (a check, no figures)

Everything is measured in this one run, on this machine. Reported are the
median over repeats of: the plain Python model (`RCCIEngineModel.step`); the
FMU stepped one cycle at a time with inputs set and outputs read every cycle,
three ways: fmpy's ctypes functions called with value-reference and value
arrays prepared once (the least a Python host pays), our master's readers and
writers (`cosim.fmi.fmu_io`: the same calls plus the supervisor's heartbeat
and value conversion), and fmpy's list API (`FMU2Slave.setReal`/`doStep`/
`getReal`/`getBoolean`/`getInteger`, as a plain fmpy script calls it); the FMU
with 10-cycle steps (doStep only); and the bare FMI round trip through our
master's readers, a 1 us doStep plus set/get with no cycle computed, as the
baseline of the per-call overhead. Target: under 1 ms per cycle through the
FMU. Then the native FMU (built from the sources into a temp folder unless
--native is given) the same ways, its ratio to the pythonfmu FMU on each path
(target: at least 20x faster, read on the prepared ctypes calls), and its
C-only cost per cycle: set, doStep and get timed inside a C host
(tests/c_host/native_host.c, target: at most 5 us).
"""
from __future__ import annotations

import argparse
import ctypes
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Tuple

import numpy as np

from cosim.fmi.c_build import SourceGroup, compile_binary, compilers, fmpy_headers
from cosim.tools.build import build
from cosim.tools.native_build import build_native
from cosim.fmi.fmu_io import FMUInstance
from fmu_plant.engine import FQ0, SOI0, RCCIEngineModel

OUTPUTS = ["CA50", "IMEP", "T_soc", "P_soc", "SOC", "misfire", "cycle"]


def per_cycle(fn, cycles: int, repeats: int) -> Tuple[float, float]:
    """Median seconds per cycle of ``fn(cycles)`` over ``repeats`` runs: wall clock and this process's CPU time
    (on a shared machine the CPU time is the one that does not count other processes' load)."""
    walls, cpus = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn(cycles)
        walls.append((time.perf_counter() - t0) / cycles)
        cpus.append((time.process_time() - c0) / cycles)
    return statistics.median(walls), statistics.median(cpus)


def inputs(cycles: int):
    rng = np.random.default_rng(0)
    return np.column_stack([SOI0 + rng.uniform(-10, 10, cycles), FQ0 + rng.uniform(-3, 3, cycles)])


def fmu_costs(path: Path, u, n: int, repeats: int):
    """Per cycle through fmpy, as our master calls an FMU (precomputed ctypes readers, writers and doStep):
    one cycle per doStep with set/get, 10-cycle steps, bare round trip; each (wall, CPU) seconds."""
    with FMUInstance(path, logging_on=False) as fmu:
        fmu.initialize()
        write, read, step = fmu.writer(["SOI", "FQ"]), fmu.reader(OUTPUTS), fmu.stepper()
        h = 0.12
        clock = {"k": 0, "us": 0}

        def fmu_cycle(cycles):
            for soi, fq in u[:cycles]:
                write((soi, fq))
                step(clock["k"] * h, h)
                clock["k"] += 1
                read()

        def fmu_ten(cycles):
            for _ in range(cycles // 10):
                step(clock["k"] * h, 10 * h)
                clock["k"] += 10

        def fmi_round_trip(cycles):  # steps of 1 us (measured last): no cycle end is reached
            for soi, fq in u[:cycles]:
                write((soi, fq))
                step(clock["k"] * h + clock["us"] * 1e-6, 1e-6)
                clock["us"] += 1
                read()

        return (per_cycle(fmu_cycle, n, repeats), per_cycle(fmu_ten, n, repeats),
                per_cycle(fmi_round_trip, n, repeats))


def ctypes_cost(path: Path, u, n: int, repeats: int):
    """(wall, CPU) seconds per cycle, one cycle per doStep with set/get, calling the FMI 2.0 functions of
    fmpy's loaded library (its ctypes functions) with value references and value arrays prepared once and
    each status checked: no per-call bookkeeping beyond that (the values stay in the arrays)."""
    with FMUInstance(path, logging_on=False) as fmu:
        fmu.initialize()
        lib, component = fmu.slave.dll, fmu.slave.component
        refs = {name: fmu.variable(name).valueReference for name in ("SOI", "FQ", *OUTPUTS)}
        kinds = {name: fmu.variable(name).type for name in OUTPUTS}
        vr_in, values_in = (ctypes.c_uint * 2)(refs["SOI"], refs["FQ"]), (ctypes.c_double * 2)()
        gets = []
        for kind, ctype in (("Real", ctypes.c_double), ("Boolean", ctypes.c_int), ("Integer", ctypes.c_int)):
            names = [name for name in OUTPUTS if kinds[name] == kind]
            gets.append((getattr(lib, f"fmi2Get{kind}"), (ctypes.c_uint * len(names))(*[refs[m] for m in names]),
                         len(names), (ctype * len(names))()))
        set_real, do_step = lib.fmi2SetReal, lib.fmi2DoStep
        h, clock = 0.12, {"k": 0}

        def ctypes_cycle(cycles):
            for soi, fq in u[:cycles]:
                values_in[0], values_in[1] = soi, fq
                status = set_real(component, vr_in, 2, values_in)
                status |= do_step(component, clock["k"] * h, h, 1)
                clock["k"] += 1
                for get, vr, count, values in gets:
                    status |= get(component, vr, count, values)
                if status > 1:
                    raise RuntimeError(f"{path.name}: an FMI call returned status {status}")

        return per_cycle(ctypes_cycle, n, repeats)


def fmpy_api_cost(path: Path, u, n: int, repeats: int):
    """(wall, CPU) seconds per cycle through fmpy's own list API, one cycle per doStep with set/get, on an
    instance of fmpy's FMU2Slave set up as a plain fmpy script does."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(str(path))
    refs = {v.name: v.valueReference for v in md.modelVariables}
    kinds = {v.name: v.type for v in md.modelVariables}
    inputs = [refs["SOI"], refs["FQ"]]
    by_kind = {kind: [refs[name] for name in OUTPUTS if kinds[name] == kind] for kind in ("Real", "Boolean", "Integer")}
    folder = extract(str(path))
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=folder, modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName="bench")
    try:
        fmu.instantiate(loggingOn=False)
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        h, clock = 0.12, {"k": 0}

        def fmpy_cycle(cycles):
            for soi, fq in u[:cycles]:
                fmu.setReal(inputs, [soi, fq])
                fmu.doStep(clock["k"] * h, h)
                clock["k"] += 1
                fmu.getReal(by_kind["Real"]), fmu.getBoolean(by_kind["Boolean"]), fmu.getInteger(by_kind["Integer"])

        cost = per_cycle(fmpy_cycle, n, repeats)
        fmu.terminate()
        fmu.freeInstance()
        return cost
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def c_cost_per_cycle(fmu: Path, folder: Path, n: int) -> Tuple[float, float]:
    """Seconds per cycle (set, doStep, get) timed in the C host at the nominal inputs: wall clock, CPU time."""
    from fmpy import extract, read_model_description

    exe = folder / "native_host"
    if not exe.is_file():
        host = Path(__file__).resolve().parents[1] / "tests" / "c_host" / "native_host.c"
        compile_binary(host.parent, [SourceGroup((host.name,), ("-std=c99", "-D_POSIX_C_SOURCE=200809L", "-O2"))],
                       "linux", compilers()["linux"], exe, include_dirs=[str(fmpy_headers())], program=True,
                       libraries=["-ldl"])
    unzipped = folder / f"{fmu.stem}_unzipped"
    if not unzipped.is_dir():
        extract(str(fmu), str(unzipped))
    guid = read_model_description(str(fmu)).guid
    done = subprocess.run([str(exe), str(unzipped / "binaries" / "linux64" / "RCCIEngine.so"), guid, "0.12", "0,1",
                           "2,3,4,5,6", "-", "-"], input=f"{SOI0} {FQ0}\n", capture_output=True, text=True,
                          env={**os.environ, "NATIVE_HOST_TIME": str(n)}, check=True)
    words = done.stdout.split()  # us_per_step WALL cpu CPU
    return float(words[1]) * 1e-6, float(words[3]) * 1e-6


ROWS = {"ctypes": "1 cycle per doStep, set + get, fmpy's ctypes functions, arrays prepared once",
        "master": "the same through our master's readers and writers (cosim.fmi.fmu_io)",
        "fmpy": "the same through fmpy's list API (setReal, getReal, ...)",
        "ten": "10 cycles per doStep",
        "round trip": "baseline: FMI round trip (as master), no cycle computed"}


def report(n: int, repeats: int, t_py, costs, c_only, native_name: str) -> None:
    """Print the figures and the targets' verdicts."""
    def us(t):
        return f"{t[0] * 1e6:8.1f} us {t[1] * 1e6:8.1f} us"

    print(f"plant cost per engine cycle ({n} cycles x {repeats} repeats, medians), {sys.platform}, "
          f"load average {os.getloadavg()[0]:.1f}; wall clock, CPU time")
    print(f"  {'Python model (RCCIEngineModel.step)':78s}{us(t_py)}")
    print("pythonfmu FMU, through fmpy")
    for key, label in ROWS.items():
        t = costs["pythonfmu"][key]
        ratio = "" if key == "round trip" else f"   CPU ratio to Python {t[1] / t_py[1]:5.2f}"
        print(f"  {label:78s}{us(t)}{ratio}")
    t_fmu = costs["pythonfmu"]["master"]
    verdict = "meets" if t_fmu[1] < 1e-3 else "MISSES"
    print(f"target < 1000 us (CPU) per cycle through the FMU: {verdict} ({t_fmu[1] * 1e6:.0f} us)")
    print(f"native FMU ({native_name}), through fmpy")
    for key, label in ROWS.items():
        t, p = costs["native"][key], costs["pythonfmu"][key]
        ratio = "" if key == "round trip" else (f"   pythonfmu FMU / native {p[0] / t[0]:6.1f} (wall) "
                                               f"{p[1] / t[1]:6.1f} (CPU)")
        print(f"  {label:78s}{us(t)}{ratio}")
    print(f"  {'C only: set + doStep + get in a C host':78s}{us(c_only)}")
    ratios = {key: costs["pythonfmu"][key][1] / costs["native"][key][1] for key in ("ctypes", "master", "fmpy")}
    print(f"target native >= 20x faster than the pythonfmu FMU through fmpy, read on the prepared ctypes calls (CPU): "
          f"{'meets' if ratios['ctypes'] >= 20 else 'MISSES'} ({ratios['ctypes']:.1f}x; our master's readers "
          f"{ratios['master']:.1f}x; fmpy's list API {ratios['fmpy']:.1f}x)")
    print(f"target C-only cost <= 5 us per cycle (CPU): {'meets' if c_only[1] <= 5e-6 else 'MISSES'} "
          f"({c_only[1] * 1e6:.1f} us)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cycles", type=int, default=3000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--fmu", help="engine FMU (default: build ours into a temp folder)")
    ap.add_argument("--native", help="native engine FMU, FMI 2.0 (default: build ours into a temp folder)")
    ap.add_argument("--smoke", action="store_true", help="50 cycles, 1 repeat: a check that this script works")
    args = ap.parse_args(argv)
    if args.smoke:
        args.cycles, args.repeats = 50, 1
    n = args.cycles
    u = inputs(n)
    tmp = tempfile.TemporaryDirectory()
    fmu_path = Path(args.fmu) if args.fmu else build(["RCCIEngine"], Path(tmp.name))[0]

    model = RCCIEngineModel()

    def python_model(cycles):
        for soi, fq in u[:cycles]:
            model.step(soi, fq)

    t_py = per_cycle(python_model, n, args.repeats)
    native_path = Path(args.native) if args.native else build_native("RCCIEngine", "2", Path(tmp.name) / "native.fmu",
                                                                   targets=("linux",), echo=lambda _: None)
    costs = {}  # FMU -> path -> (wall, CPU) seconds per cycle
    for fmu, path in (("pythonfmu", fmu_path), ("native", native_path)):
        master, ten, round_trip = fmu_costs(path, u, n, args.repeats)
        costs[fmu] = {"ctypes": ctypes_cost(path, u, n, args.repeats), "master": master,
                      "fmpy": fmpy_api_cost(path, u, n, args.repeats), "ten": ten, "round trip": round_trip}
    samples = [c_cost_per_cycle(native_path, Path(tmp.name), n) for _ in range(args.repeats)]
    c_only = tuple(statistics.median(s[i] for s in samples) for i in range(2))
    report(n, args.repeats, t_py, costs, c_only, native_path.name)
    tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
