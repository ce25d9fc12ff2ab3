"""Fault isolation: `rcci-cosim run` with FMUs that segfault, hang in doStep, return fmi2Error
or fmi2Fatal, or put NaN on an output at a given cycle. Each run exits 1 within --step-timeout + a few
seconds with a message naming the FMU, the call and the cycle; the rows before the fault are kept and
the metadata holds the error. Ctrl-C keeps every row and exits 130, even with a hung FMU."""
from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fault_fmu import build_fault_fmu

pytestmark = pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None,
                                reason="the fault FMUs need a C compiler")

FAULT_CYCLE = 12
TIMEOUT = 2.0  # --step-timeout in these tests [s]
#: fault -> (FMI call named, cycle named, rows kept, signal)
EXPECTED = {
    "segfault": ("crashed (SIGSEGV) in fmi2DoStep", FAULT_CYCLE, FAULT_CYCLE - 1, "SIGSEGV"),
    "hang": (f"did not return from fmi2DoStep within {TIMEOUT:g} s", FAULT_CYCLE, FAULT_CYCLE - 1, None),
    "error": ("fmi2DoStep returned ERROR", FAULT_CYCLE, FAULT_CYCLE - 1, None),
    "fatal": ("fmi2DoStep returned FATAL", FAULT_CYCLE, FAULT_CYCLE - 1, None),
    # NaN appears at the end of doStep 12 and is read as the command for cycle 13
    "nan": ("fmi2GetReal returned a non-finite output SOI = nan", FAULT_CYCLE + 1, FAULT_CYCLE, None),
}


def cli(*args, **kw):
    """The CLI as a user starts it; SIGINT restored to its default, as in a terminal (a shell that runs
    pytest in the background makes its children ignore it, and then Ctrl-C would never arrive)."""
    return subprocess.Popen([sys.executable, "-m", "cosim", *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL), **kw)


def _children(pid: int):
    """Process ids whose parent is ``pid`` (Linux /proc)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def rows(csv: Path) -> int:
    return len(csv.read_text().splitlines()) - 1


@pytest.fixture(scope="module")
def fault_fmus(tmp_path_factory):
    root = tmp_path_factory.mktemp("fault_fmus")
    return {f: build_fault_fmu(root / f, f, FAULT_CYCLE) for f in (*EXPECTED, "none")}


@pytest.mark.parametrize("fault", list(EXPECTED))
def test_a_failing_controller_fmu_is_reported_and_its_rows_kept(fault, fault_fmus, plant_fmu, tmp_path):
    call, cycle, kept, sig = EXPECTED[fault]
    start = time.monotonic()
    p = cli("run", "fig2", "--plant", plant_fmu, "--controller", fault_fmus[fault], "--out", tmp_path,
            "--step-timeout", TIMEOUT)
    out, err = p.communicate(timeout=120)
    elapsed = time.monotonic() - start
    assert p.returncode == 1, err
    assert elapsed < TIMEOUT + 15, elapsed  # startup + the run + the timeout
    line = err.strip().splitlines()[-1]
    assert line.startswith("error: controller FMU FaultController.fmu"), line
    assert call in line and f"at cycle {cycle}" in line, line
    csv = tmp_path / "FaultController.csv"
    assert f"results up to cycle {kept} kept in {csv}" in line
    assert rows(csv) == kept
    meta = json.loads((tmp_path / "FaultController.json").read_text())
    assert meta["completed"] is False and meta["cycles_done"] == kept
    assert call in meta["error"] and meta["signal"] == sig


def test_a_plant_fmu_that_puts_nan_on_an_output_is_named(fault_fmus, tmp_path, built):
    plant = build_fault_fmu(tmp_path / "plant", "nan", 5, role="plant")
    p = cli("run", "fig2", "--plant", plant, "--controller", built("PSSC"), "--out", tmp_path / "out")
    _, err = p.communicate(timeout=120)
    assert p.returncode == 1
    assert "plant FMU FaultPlant.fmu (FaultPlant) at cycle 5: fmi2GetReal returned a non-finite output CA50 = nan" \
        in err
    assert rows(tmp_path / "out" / "PSSC.csv") == 4


def test_the_reporting_process_never_loads_an_fmu_binary(fault_fmus, plant_fmu, tmp_path):
    code = ("import sys; from cosim.runtime import jobs\n"
            f"r = jobs.run_job(jobs.JobSpec('fig2', {str(plant_fmu)!r}, {str(fault_fmus['segfault'])!r}, "
            f"{str(tmp_path)!r}, step_timeout=5))\n"
            "maps = open('/proc/self/maps').read()\n"
            "print(r.status, 'FaultController' in maps, 'RCCIEngine' in maps)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.stdout.split() == ["crashed", "False", "False"], done.stderr


def _interrupt_when_rows(p, csv: Path, at_least: int = 20, limit: float = 60.0) -> int:
    deadline = time.monotonic() + limit
    while time.monotonic() < deadline:
        if csv.is_file() and rows(csv) >= at_least:
            break
        time.sleep(0.1)
    seen = rows(csv)
    p.send_signal(signal.SIGINT)  # what Ctrl-C sends to the foreground process (the worker has its own session)
    return seen


def test_ctrl_c_keeps_every_row_and_exits_130(fault_fmus, plant_fmu, tmp_path):
    p = cli("run", "fig2", "--plant", plant_fmu, "--controller", fault_fmus["none"], "--out", tmp_path,
            "--cycles", 100_000)
    seen = _interrupt_when_rows(p, tmp_path / "FaultController.csv")
    _, err = p.communicate(timeout=30)
    assert p.returncode == 130, err
    meta = json.loads((tmp_path / "FaultController.json").read_text())
    n = rows(tmp_path / "FaultController.csv")
    assert n >= seen and meta["cycles_done"] == n and meta["completed"] is False
    assert meta["status"] == "interrupted" and f"results up to cycle {n} kept" in err


def _run_into_the_hung_call(fault_fmus, plant_fmu, tmp_path):
    """``rcci-cosim run`` with the hanging controller and no step timeout, once it has written the rows
    before the hung cycle (the worker is then inside, or about to enter, the hung fmi2DoStep)."""
    p = cli("run", "fig2", "--plant", plant_fmu, "--controller", fault_fmus["hang"], "--out", tmp_path,
            "--step-timeout", 0)
    csv = tmp_path / "FaultController.csv"
    deadline = time.monotonic() + 60
    while not (csv.is_file() and rows(csv) == FAULT_CYCLE - 1) and time.monotonic() < deadline:
        time.sleep(0.1)
    return p


@pytest.mark.skipif(not Path("/proc/self/stat").is_file(), reason="finds the worker through /proc")
def test_a_worker_ends_when_the_cli_is_killed_even_inside_a_hung_call(fault_fmus, plant_fmu, tmp_path):
    """kill -9 of the CLI (or of a campaign) must not leave its worker writing into the job's folder."""
    p = _run_into_the_hung_call(fault_fmus, plant_fmu, tmp_path)
    workers = _children(p.pid)
    assert workers, "the run's worker process was not found"
    p.kill()
    p.communicate(timeout=30)
    deadline = time.monotonic() + 10
    while any(Path(f"/proc/{w}").exists() for w in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    alive = [w for w in workers if Path(f"/proc/{w}").exists()
             and Path(f"/proc/{w}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"]
    assert not alive, f"worker(s) {alive} outlived the killed CLI"


def test_ctrl_c_during_a_hung_call_without_timeout_still_exits_130(fault_fmus, plant_fmu, tmp_path):
    p = _run_into_the_hung_call(fault_fmus, plant_fmu, tmp_path)
    time.sleep(0.5)  # inside the hung doStep now
    p.send_signal(signal.SIGINT)
    start = time.monotonic()
    _, err = p.communicate(timeout=30)
    assert p.returncode == 130, err
    assert time.monotonic() - start < 15
    assert rows(tmp_path / "FaultController.csv") == FAULT_CYCLE - 1
    meta = json.loads((tmp_path / "FaultController.json").read_text())
    assert meta["status"] == "interrupted" and meta["cycles_done"] == FAULT_CYCLE - 1


def test_step_timeout_must_be_seconds(plant_fmu, tmp_path):
    p = cli("run", "fig2", "--plant", plant_fmu, "--step-timeout", "-1", "--out", tmp_path)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 2 and "--step-timeout" in err


def test_regress_reports_a_crashing_candidate_as_a_failing_run(fault_fmus, built, tmp_path):
    reference = Path(__file__).resolve().parents[1] / "models" / "reference"
    ours = built("RCCIEngine").parent
    built("PSSC")
    p = cli("regress", "--baseline", reference, "--fmus", ours, "--controller", fault_fmus["segfault"],
            "--compare-to", "PSSC", "--scenarios", "fig2", "fig3", "--report", tmp_path)
    out, err = p.communicate(timeout=180)
    assert p.returncode == 1, err
    assert out.count("the candidate run crashed (exit 1): controller FMU FaultController.fmu crashed (SIGSEGV) "
                     "in fmi2DoStep at cycle 12") == 2, out  # both runs ended, each with its message
    assert "FAIL: 0 of 2 runs" in out


def test_an_fmi3_fmu_that_crashes_is_named_with_its_fmi3_call(plant_fmu, tmp_path):
    fmu = build_fault_fmu(tmp_path / "fmu", "segfault", 7, fmi_version="3.0")
    p = cli("run", "fig2", "--plant", plant_fmu, "--controller", fmu, "--out", tmp_path / "out")
    _, err = p.communicate(timeout=120)
    assert p.returncode == 1
    assert "controller FMU FaultController.fmu crashed (SIGSEGV) in fmi3DoStep at cycle 7; results up to cycle 6" \
        in err


def test_regress_step_timeout_ends_a_hanging_candidate_run(fault_fmus, built, tmp_path):
    reference = Path(__file__).resolve().parents[1] / "models" / "reference"
    p = cli("regress", "--baseline", reference, "--fmus", built("RCCIEngine").parent, "--controller",
            fault_fmus["hang"], "--compare-to", "PSSC", "--scenarios", "fig2", "--report", tmp_path,
            "--step-timeout", 1.5)
    out, err = p.communicate(timeout=120)
    assert p.returncode == 1, err
    assert "the candidate run hung (exit 1): controller FMU FaultController.fmu did not return from fmi2DoStep " \
           "within 1.5 s at cycle 12" in out


def test_the_fault_fmus_pass_fmpy_validate_and_the_interface_checks(fault_fmus, tmp_path):
    from cosim.loop import contract
    from cosim.tools.build import fmpy_problems

    plant = build_fault_fmu(tmp_path, "nan", 5, role="plant")
    for fmu, role in [(fault_fmus["segfault"], "controller"), (plant, "plant")]:
        assert fmpy_problems(fmu) == []
        assert contract.interface_problems(fmu, role, h=0.12) == []
