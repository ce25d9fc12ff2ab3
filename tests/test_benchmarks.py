"""Every benchmark's --smoke mode runs to its end, so that the scripts in benchmarks/ keep working.

Smoke modes run each path on a few cycles and give no figures worth reading; the figures come
from the full runs, on demand (see each script's docstring).
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from cfmu import compiler

ROOT = Path(__file__).resolve().parents[1]


def smoke(script: str, *args: str) -> str:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    done = subprocess.run([sys.executable, str(ROOT / "benchmarks" / script), "--smoke", *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, (done.stdout[-2000:], done.stderr[-3000:])
    return done.stdout


@pytest.fixture(scope="module")
def fmus(built):
    for name in ("RCCIEngine", "PSSC", "DSMC"):
        path = built(name)
    return path.parent


def test_closed_loop_benchmark_builds_its_fmus_and_measures_every_path():
    """Without --fmus: the FMUs it builds serve the per-job part too."""
    out = smoke("closed_loop.py")
    assert "FMU/direct" in out and "isolated worker" in out and "1 job(s) of 20 cycles" in out


def test_plant_benchmark_smoke(fmus):
    assert "baseline: FMI round trip" in smoke("plant.py", "--fmu", str(fmus / "RCCIEngine.fmu"))


def test_controller_benchmark_smoke(fmus):
    out = smoke("controller.py", "--fmu", str(fmus / "PSSC.fmu"))
    assert "PSSC+ step" in out and "FMU step / Python step" in out


def test_soak_benchmark_smoke(fmus):
    out = smoke("soak.py", "--fmus", str(fmus))
    assert "growth 20 -> 40 cycles" in out and "RSS at cycle" in out


def test_campaign_benchmark_smoke(fmus):
    out = smoke("campaign.py", "--fmus", str(fmus))
    assert "| local, 2 workers |" in out and "A fresh process per job" in out


@pytest.mark.skipif(compiler() is None, reason="the foreign engine FMU needs a C compiler")
def test_arx_process_noise_benchmark_smoke():
    out = smoke("arx_process_noise.py")
    assert "model     CA50  std" in out and "physical  CA50  std" in out and "CA50 std physical / model" in out
