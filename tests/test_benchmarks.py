"""Every benchmark's --smoke mode runs to its end, started as its docstring says (``python benchmarks/X.py``
from the repository root, the project installed), so that the scripts in benchmarks/ keep working.

Smoke modes run each path on a few cycles and give no figures worth reading; the figures come
from the full runs, on demand (see each script's docstring).
"""
from __future__ import annotations

import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from cfmu import compiler

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    """smoke(script, *args) -> the stdout of ``python benchmarks/<script> --smoke *args`` from the repository
    root, as its docstring says, with this checkout's packages importable as ``pip install .`` installs them
    (links to them in a folder of their own, on PYTHONPATH) and the root itself not: a benchmark imports what
    the installed project and its own folder give."""
    site = tmp_path_factory.mktemp("installed")
    setup = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["tool"]["setuptools"]
    for pattern in setup["packages"]["find"]["include"]:
        (site / pattern.rstrip("*")).symlink_to(ROOT / pattern.rstrip("*"))
    path = [str(site), *(p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep)
                         if p and Path(p).resolve() != ROOT)]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(path)}

    def run(script: str, *args: str) -> str:
        done = subprocess.run([sys.executable, str(Path("benchmarks") / script), "--smoke", *args], cwd=ROOT,
                              env=env, capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, (done.stdout[-2000:], done.stderr[-3000:])
        return done.stdout

    return run


@pytest.fixture(scope="module")
def fmus(built, native_fmu_dir):
    """Our Python FMUs, and native/ beside them: a folder as `build` and `build --native` leave models/fmu."""
    for name in ("RCCIEngine", "PSSC", "DSMC"):
        built(name)
    return native_fmu_dir


def test_closed_loop_benchmark_builds_its_fmus_and_measures_every_path(smoke):
    """Without --fmus: the FMUs it builds serve the per-job part and the native loop too."""
    out = smoke("closed_loop.py")
    assert "FMU/direct" in out and "isolated worker" in out and "1 job(s) of 20 cycles" in out
    assert "native RCCIEngine + native PSSC (master)" in out and "native/Python speed-up" in out


def test_native_controller_benchmark_smoke(smoke):
    out = smoke("controller_native.py")
    assert "native step / bare warm DAQP" in out and "native PSSC+ step / native PSSC step" in out


def test_plant_benchmark_smoke(fmus, smoke):
    assert "baseline: FMI round trip" in smoke("plant.py", "--fmu", str(fmus / "RCCIEngine.fmu"))


def test_controller_benchmark_smoke(fmus, smoke):
    out = smoke("controller.py", "--fmu", str(fmus / "PSSC.fmu"))
    assert "PSSC+ step" in out and "FMU step / Python step" in out


def test_soak_benchmark_smoke(fmus, smoke):
    out = smoke("soak.py", "--fmus", str(fmus))
    assert "growth 20 -> 40 cycles" in out and "RSS at cycle" in out


def test_campaign_benchmark_smoke(fmus, smoke):
    out = smoke("campaign.py", "--fmus", str(fmus))
    assert "| local, 2 workers |" in out and "A fresh process per job" in out


def test_campaign_benchmark_compares_the_native_and_the_python_fmus(fmus, smoke):
    out = smoke("campaign.py", "--kinds", "--fmus", str(fmus))
    assert "fig5_seeds.toml (4 jobs)" in out and "| native | 4 |" in out and "| python | 4 |" in out


@pytest.mark.skipif(compiler() is None, reason="the foreign engine FMU needs a C compiler")
def test_arx_process_noise_benchmark_smoke(smoke):
    out = smoke("arx_process_noise.py")
    assert "model     CA50  std" in out and "physical  CA50  std" in out and "CA50 std physical / model" in out
