"""Closed-loop CA50 spread of a PSSC built on a black-box ARX model, with the filter's process noise the
model's own (``process_std`` of the identified model) or the physical model's by position.

    nice -n 5 python benchmarks/arx_process_noise.py [--cycles 2000] [--noise 0.2] [--out DIR]
    python benchmarks/arx_process_noise.py --smoke

The engine is the foreign C engine FMU of the walk-through "Bring your own engine" (``tests/foreign_engine.py``,
compiled with ``cc``; its ``noise`` parameter adds seeded uniform noise of that half-width [bar] to IMEP, the
same sequence in every run). Through the public command line, in a fresh folder: ``linearize`` (default
settings: ARX na = 1, nb = 2, 4 states CA50, IMEP, SOI(k-1), FQ(k-1)), ``build --model``, then one ``run`` of
a constant-target scenario per case:

* ``model``: the controller FMU's defaults (the filter takes the model's own ``process_std``);
* ``physical``: ``--set controller.process_std[j]=...`` with the physical model's defaults
  (``fmu_controller.controller.PHYSICAL_PROCESS_STD``) given by position.

Prints the standard deviation of CA50 and IMEP over the cycles after the first 50 (and per quarter of them) and
the ratio physical / model. ``--smoke``: a few dozen cycles (and a short identification), so that the test
suite keeps this script working.
On demand only, not in CI.
"""
from __future__ import annotations

import argparse
import csv
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from fmu_controller.controller import PHYSICAL_PROCESS_STD

ROOT = Path(__file__).resolve().parent.parent
SETTLE = 50  # cycles left out of the spread (the start-up transient)

SCENARIO = """name = "foreign_hold"
cycles = {cycles}
[operating]
N_e = 1500.0
[targets]
CA50 = [[1, 12.0]]
IMEP = [[1, 800.0]]
"""


def cosim(*args, cwd: Path) -> str:
    done = subprocess.run([sys.executable, "-m", "cosim", *map(str, args)], cwd=cwd, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"rcci-cosim {' '.join(map(str, args))}: exit {done.returncode}\n{done.stderr}")
    return done.stdout


def spread(csv_path: Path, signal: str, parts: int = 4) -> tuple:
    """(std of ``signal`` after the first SETTLE cycles, [std of each of ``parts`` equal parts])."""
    with open(csv_path, newline="") as f:
        values = [float(row[signal]) for row in csv.DictReader(f)][SETTLE:]
    size = len(values) // parts
    return statistics.pstdev(values), [statistics.pstdev(values[i * size:(i + 1) * size]) for i in range(parts)]


def measure(cycles: int, noise: float, work: Path, excitation: int = 1500) -> dict:
    sys.path.insert(0, str(ROOT / "tests"))
    import foreign_engine

    fmu = foreign_engine.build(work / "fmi2", "2.0")
    cmap = foreign_engine.write_map(work)
    cosim("linearize", "--plant", fmu, "--map", cmap, "--cycles", excitation, "--out", work / "foreign.json", cwd=work)
    cosim("build", "--model", work / "foreign.json", "--out", work / "fmus", cwd=work)
    (work / "hold.toml").write_text(SCENARIO.format(cycles=cycles))
    physical = [f"controller.process_std[{j + 1}]={v:g}" for j, v in enumerate(PHYSICAL_PROCESS_STD)]
    cases = {"model": [], "physical": physical}
    out = {}
    for name, sets in cases.items():
        cosim("run", "hold.toml", "--plant", fmu, "--map", cmap, "--controller", work / "fmus" / "PSSC.fmu",
              "--set", f"plant.noise={noise:g}", *[a for s in sets for a in ("--set", s)], "--out", work / name,
              cwd=work)
        out[name] = {s: spread(work / name / "PSSC.csv", s) for s in ("CA50", "IMEP")}
    return out


def report(out: dict, cycles: int, noise: float) -> None:
    print(f"{cycles} cycles, IMEP noise +-{noise:g} bar (uniform), std over cycles {SETTLE + 1}..{cycles}")
    for name, signals in out.items():
        for signal, (total, parts) in signals.items():
            unit = "CAD" if signal == "CA50" else "kPa"
            print(f"  {name:9s} {signal:5s} std {total:.4g} {unit}  (quarters: "
                  + ", ".join(f"{p:.4g}" for p in parts) + ")")
    ratio = out["physical"]["CA50"][0] / out["model"]["CA50"][0]
    print(f"CA50 std physical / model: {ratio:.3f} ({100 * (ratio - 1):+.1f} %)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cycles", type=int, default=2000)
    ap.add_argument("--noise", type=float, default=0.2, help="IMEP noise half-width [bar] (default 0.2 = 20 kPa)")
    ap.add_argument("--out", metavar="DIR", help="work folder (default: a temporary one)")
    ap.add_argument("--smoke", action="store_true", help="a few dozen cycles (the test suite's check)")
    a = ap.parse_args(argv)
    cycles = SETTLE + 12 if a.smoke else a.cycles
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(a.out or tmp).resolve()
        work.mkdir(parents=True, exist_ok=True)
        report(measure(cycles, a.noise, work, excitation=150 if a.smoke else 1500), cycles, a.noise)
    return 0


if __name__ == "__main__":
    sys.exit(main())
