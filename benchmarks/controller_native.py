"""Cost of one native PSSC cycle, timed in C: rcci_law_step against a bare DAQP solve of the same QPs.

    python benchmarks/controller_native.py [--cycles 3000] [--repeats 10] [--preview 5] [--N 5] [--build-dir DIR]
    python benchmarks/controller_native.py --smoke     # 60 cycles, 1 pass (a check, no figures)

The sequence is benchmarks/controller.py's (``closed_loop``: the linear design model with process and
measurement noise, targets changing every 50 cycles between admissible and inadmissible set points, so
the active set changes), recorded with the Python CycleController, default settings with ``preview``.
Its measurements, targets, commands and the QP vectors DAQP was given go to a data file; the C program
benchmarks/controller_native.c, linked with the controller's generated design, the law and the
vendored DAQP (cosim.tools.native_build.law_library), replays them (see its header for the three paths).
No Python runs while the C program times.

Targets: native PSSC step / bare warm DAQP solve <= 1.3, both as medians per call and as means per pass
in the thread's CPU time (the warm solve is what the law's solve does; the step adds the filter, the target
trajectory with its projections, the QP vectors and the output); the native PSSC+ step (its preset with
the steady-state map, on the same measurements and targets) <= 2 x the native PSSC step.  The means per
pass in wall-clock time are printed beside them: on a shared machine they take in other processes' time
slices.
"""
from __future__ import annotations

import argparse
import struct
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from controller import MODEL_FILE, closed_loop  # benchmarks/controller.py, beside this script
from cosim.fmi.c_build import c_compiler
from fmu_controller.controller import MAX_PREVIEW, ControllerSettings, CycleController
from fmu_controller.linear_model import LinearModel
from cosim.tools.native_build import law_library
from fmu_controller.native_design import write_design
from fmu_controller.psscplus_fmu import PSSC_PLUS

PROGRAM = Path(__file__).with_suffix(".c")
TARGET = 1.3
PLUS_TARGET = 2.0


def write_data(path: Path, meas, u_out, qps) -> None:
    """The C program's input: (cycles, vector length) as ints, then one row of doubles per cycle."""
    nvec = sum(len(v) for v in qps[0])
    with path.open("wb") as fh:
        fh.write(struct.pack("<2i", len(meas), nvec))
        for (ca, im, car, imr, pca, pim), u, vecs in zip(meas, u_out, qps):
            row = np.concatenate([[ca, im, car, imr], pca[:MAX_PREVIEW], pim[:MAX_PREVIEW], u, *vecs])
            fh.write(row.astype("<f8").tobytes())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cycles", type=int, default=3000)
    ap.add_argument("--repeats", type=int, default=10, help="timed passes over the sequence (after one warm-up)")
    ap.add_argument("--N", type=int, default=5)
    ap.add_argument("--preview", type=int, default=5)
    ap.add_argument("--model", default=str(MODEL_FILE))
    ap.add_argument("--build-dir", help="folder for the design and the program "
                    "(default: a temporary one)")
    ap.add_argument("--smoke", action="store_true", help="60 cycles, 1 timed pass: a check, no figures")
    args = ap.parse_args(argv)
    if args.smoke:
        args.cycles, args.repeats = 60, 1
    cc = c_compiler()
    if cc is None:
        print("no C compiler (cc, gcc, clang or $CC): nothing to time")
        return 1
    model = LinearModel.from_json(args.model)
    ctrl = CycleController(model, ControllerSettings(N=args.N, preview=args.preview))
    with tempfile.TemporaryDirectory() as tmp:
        build = Path(args.build_dir or tmp)
        _, design_c = write_design(ctrl, build / "design")          # before the controller steps
        plus = ControllerSettings(N=args.N, preview=args.preview, **{k: v for k, v in PSSC_PLUS.items() if k != "preview"})
        _, plus_c = write_design(CycleController(model, plus), build / "design_plus", "design_plus",
                                 "rcci_law_design_plus")
        meas, qps, _, _, u_out = closed_loop(ctrl, model, args.cycles)
        write_data(build / "sequence.bin", meas, u_out, qps)
        exe = law_library([design_c, plus_c], build / "controller_native", main=[PROGRAM], compiler=cc)
        out = subprocess.run([str(exe), str(build / "sequence.bin"), str(args.repeats)], capture_output=True,
                             text=True, check=True).stdout
    values = dict(line.split() for line in out.splitlines() if len(line.split()) == 2)
    law, warm, cold = (float(values[k]) for k in ("law_step_us", "bare_warm_us", "bare_cold_us"))
    print(f"model {Path(args.model).name}, N = {args.N}, preview = {args.preview}, {args.cycles} cycles x "
          f"{args.repeats} passes, {sys.platform}, {Path(cc).name}")
    print(f"{'path (medians per cycle, timed in C)':52s} {'us':>8s}  max |du| vs Python")
    print(f"{'native PSSC step (rcci_law_step)':52s} {law:8.2f}  {float(values['max_du_law_vs_python']):.1e}")
    print(f"{'  its solve_time output (QP vectors, DAQP, fallbacks)':52s} {float(values['law_solve_time_us']):8.2f}")
    print(f"{'bare DAQP, warm workspace: update + solve':52s} {warm:8.2f}  {float(values['max_du_warm_vs_python']):.1e}")
    print(f"{'bare DAQP, cold: daqp_quadprog (setup + solve)':52s} {cold:8.2f}  {float(values['max_du_cold_vs_python']):.1e}")
    print(f"{'  90 % / 99 % of the steps within':52s} {float(values['law_step_p90_us']):8.2f} / "
          f"{float(values['law_step_p99_us']):.2f}")
    print(f"{'  (bare DAQP warm: 90 % / 99 %)':52s} {float(values['bare_warm_p90_us']):8.2f} / "
          f"{float(values['bare_warm_p99_us']):.2f}")
    plus_step = float(values["plus_step_us"])
    print(f"{'native PSSC+ step (preset, with the steady-state map)':52s} {plus_step:8.2f}")
    law_pass, warm_pass = float(values["law_pass_cpu_us"]), float(values["bare_warm_pass_cpu_us"])
    law_wall, warm_wall = float(values["law_pass_mean_us"]), float(values["bare_warm_pass_mean_us"])
    print(f"{'means over a pass (no clock per call), CPU time':52s} {'us':>8s}  (wall-clock)")
    print(f"{'  native PSSC step':52s} {law_pass:8.2f}  ({law_wall:.2f})")
    print(f"{'  bare DAQP warm':52s} {warm_pass:8.2f}  ({warm_wall:.2f})")
    print(f"one clock read (clock_gettime, CLOCK_MONOTONIC): {float(values['clock_read_ns']):.0f} ns; the step makes two "
          "for its solve_time output")
    print(f"native step / bare warm DAQP, means per pass in wall-clock time: {law_wall / warm_wall:.2f} (other "
          "processes' time slices included: no target)")
    for label, ratio in (("medians per call", law / warm), ("means per pass (CPU time)", law_pass / warm_pass)):
        print(f"native step / bare warm DAQP, {label}: {ratio:.2f} (target <= {TARGET}: "
              f"{'met' if ratio <= TARGET else 'MISSED'})")
    print(f"native step / bare cold DAQP, medians per call: {law / cold:.2f}")
    print(f"native PSSC+ step / native PSSC step, medians per call: {plus_step / law:.2f} (target <= {PLUS_TARGET}: "
          f"{'met' if plus_step / law <= PLUS_TARGET else 'MISSED'})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
