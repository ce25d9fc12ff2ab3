"""rcci-cosim campaign as a user types it: local pool and --dask local, resume, a failing job.

Every job runs in the job runner's isolated worker processes (cosim.runtime.jobs), on
the local pool or inside Dask workers; this process never loads an FMU.
Few cycles per job keep the time small.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from cosim.tools import campaign
from cosim.cli.main import main

ROOT = Path(__file__).resolve().parents[1]
CYCLES = 5


def _file(tmp_path, fmus: Path, body: str, name: str = "c") -> Path:
    p = tmp_path / f"{name}.toml"
    p.write_text(f'name = "{name}"\nplant = "{fmus / "RCCIEngine.fmu"}"\n' + body)
    return p


def _jobs(path: Path, fmus: Path):
    return campaign.expand(campaign.load_campaign(path), fmus)


def _status(out: Path, jobs):
    return [(campaign.read_result(out, j) or {}).get("status") for j in jobs]


@pytest.fixture(scope="module")
def fmus(built):
    for name in ("RCCIEngine", "PSSC", "DSMC"):
        built(name)
    return built("RCCIEngine").parent


@pytest.fixture(scope="module")
def grid_campaign(fmus, tmp_path_factory):
    """2 scenarios x 2 controllers x 5 seeds x 2 grid values = 40 jobs, run on the local pool."""
    tmp = tmp_path_factory.mktemp("campaign")
    path = _file(tmp, fmus, f'scenarios = ["fig5a", "fig5b"]\ncontrollers = ["{fmus / "PSSC.fmu"}", '
                            f'"{fmus / "DSMC.fmu"}"]\nseeds = {{ from = 1, count = 5 }}\ncycles = {CYCLES}\n'
                            '[grid]\n"controller.N" = [3, 8]\n')
    out = tmp / "local"
    t = time.perf_counter()
    code = main(["campaign", str(path), "--out", str(out), "--workers", "2", "--fmus", str(fmus)])
    return path, out, code, time.perf_counter() - t


def test_grid_campaign_completes_with_tables_and_figures(grid_campaign, fmus):
    path, out, code, _ = grid_campaign
    jobs = _jobs(path, fmus)
    assert code == 0 and len(jobs) == 40 and _status(out, jobs) == ["completed"] * 40
    rows = (out / "campaign.csv").read_text().splitlines()
    header = rows[0].split(",")
    assert len(rows) == 41 and header[:6] == ["job", "scenario", "controller", "seed", "point", "controller.N"]
    assert {"CA50_rms", "IMEP_mae", "saturated_any", "status", "error", "wall_s"} <= set(header)
    md = (out / "summary.md").read_text()
    assert "40 completed, 0 not" in md and "| fig5b | controller.N=8 | PSSC - DSMC | CA50_rms | 5 |" in md
    assert (out / "boxplots.png").stat().st_size > 10_000
    assert (out / "traces_fig5a_controller.N_3.png").is_file() and (out / "traces_fig5b_controller.N_8.png").is_file()
    record = campaign.read_result(out, jobs[0])
    assert record["cycles_done"] == CYCLES and record["metrics"]["cycles"] == CYCLES


def test_dask_local_and_a_fresh_run_give_byte_identical_csvs(grid_campaign, fmus, tmp_path):
    pytest.importorskip("distributed")
    path, local, _, _ = grid_campaign
    dask = tmp_path / "dask"
    assert main(["campaign", str(path), "--out", str(dask), "--dask", "local", "--workers", "2",
                 "--fmus", str(fmus)]) == 0
    jobs = _jobs(path, fmus)
    for j in jobs:
        a, b = campaign.job_csv(local, j), campaign.job_csv(dask, j)
        assert a.name == b.name and a.read_bytes() == b.read_bytes(), j.id
    # the Dask workers ran the FMUs they were sent, cached by SHA-256 where docs/campaigns.md says:
    # $RCCI_COSIM_CACHE/<sha256>/<file name>, by default <temp dir>/rcci-cosim-cache-<uid>/
    meta = json.loads(campaign.job_csv(dask, jobs[0]).with_suffix(".json").read_text())
    cache = Path(os.environ.get("RCCI_COSIM_CACHE") or Path(tempfile.gettempdir()) / f"rcci-cosim-cache-{os.getuid()}")
    for role, path_ in (("plant", Path(jobs[0].run.plant)), ("controller", Path(jobs[0].run.controller))):
        used = Path(meta["fmus"][role]["path"])
        assert used.parent.parent == cache and used.parent.name == meta["fmus"][role]["sha256"] != "", used
        assert used.read_bytes() == path_.read_bytes()
    # the same job as `rcci-cosim run` in a fresh process
    for j in (jobs[0], jobs[-1]):
        fresh = tmp_path / "fresh" / j.id
        done = subprocess.run([sys.executable, "-m", "cosim"] + j.run_args(fresh), capture_output=True, text=True,
                              cwd=ROOT)
        assert done.returncode == 0, done.stderr
        assert (fresh / campaign.job_csv(local, j).name).read_bytes() == campaign.job_csv(local, j).read_bytes()


def test_rerun_of_a_completed_campaign_runs_nothing_quickly(grid_campaign, fmus, capsys):
    path, out, _, first = grid_campaign
    before = {p: p.stat().st_mtime_ns for p in (out / "runs").glob("*/result.json")}
    t = time.perf_counter()
    assert main(["campaign", str(path), "--out", str(out), "--workers", "2", "--fmus", str(fmus)]) == 0
    again = time.perf_counter() - t
    err = capsys.readouterr().err
    assert "40 already done, 0 to run" in err
    assert {p: p.stat().st_mtime_ns for p in (out / "runs").glob("*/result.json")} == before
    assert again < 0.1 * first, (again, first)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["ctrl-c", "kill"])
def test_stopped_campaign_keeps_finished_jobs_and_resume_runs_only_the_rest(fmus, tmp_path, sig):
    # jobs long enough (200 cycles) that the signal comes while jobs remain, even on a loaded machine
    path = _file(tmp_path, fmus, f'scenarios = ["fig5a"]\ncontrollers = ["{fmus / "PSSC.fmu"}"]\n'
                                 'seeds = { from = 1, count = 7 }\ncycles = 200\n')
    out = tmp_path / "out"
    jobs = _jobs(path, fmus)
    cmd = [sys.executable, "-m", "cosim", "campaign", str(path), "--out", str(out), "--workers", "1",
           "--fmus", str(fmus)]
    # SIGINT as on a terminal, even when pytest runs in the background (where the shell ignores SIGINT)
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 120
    while sum(s == "completed" for s in _status(out, jobs)) < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    if sig == signal.SIGINT:  # Ctrl-C: the finished jobs are kept and the tables written
        # exit 130 as every command; the job stopped mid-run is not counted as failed (it runs again)
        assert proc.returncode == 130 and "interrupted" in err and (out / "campaign.csv").is_file(), err
        assert " completed, 0 failed;" in err, err
    finished = [j for j, s in zip(jobs, _status(out, jobs)) if s == "completed"]
    assert 2 <= len(finished) < len(jobs)
    stamps = {j.id: (campaign.job_dir(out, j) / "result.json").stat().st_mtime_ns for j in finished}
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert f"{len(finished)} already done, {len(jobs) - len(finished)} to run" in done.stderr
    assert _status(out, jobs) == ["completed"] * len(jobs)
    assert {j.id: (campaign.job_dir(out, j) / "result.json").stat().st_mtime_ns for j in finished} == stamps
    assert all(len(campaign.job_csv(out, j).read_text().splitlines()) == 200 + 1 for j in jobs)


@pytest.mark.parametrize("executor", [[], ["--dask", "local"]], ids=["local", "dask"])
def test_a_failing_controller_fmu_fails_its_jobs_only(fmus, tmp_path, capsys, executor):
    """fmi2Error at cycle 3 and a segfault at cycle 3: those jobs fail with their error, the others complete;
    on Dask the crash ends the job's isolated process, not the Dask worker."""
    from fault_fmu import build_fault_fmu

    if executor:
        pytest.importorskip("distributed")

    fault = build_fault_fmu(tmp_path / "fault", "none", cycle=3)
    path = _file(tmp_path, fmus, f'scenarios = ["fig5a"]\ncontrollers = ["{fault}"]\nseeds = [1, 2]\n'
                                 f'cycles = {CYCLES}\n[grid]\n"controller.fault" = [0, 3, 1]\n')
    out = tmp_path / "out"
    assert main(["campaign", str(path), "--out", str(out), "--workers", "2", "--fmus", str(fmus)] + executor) == 1
    jobs = _jobs(path, fmus)
    recs = {(j.seed, dict(j.point)["controller.fault"]): campaign.read_result(out, j) for j in jobs}
    for seed in (1, 2):
        assert recs[(seed, "0")]["status"] == "completed" and recs[(seed, "0")]["cycles_done"] == CYCLES
        err = recs[(seed, "3")]
        assert err["status"] == "failed" and err["exit_code"] == 1 and err["cycles_done"] == 2
        assert "fmi2DoStep" in err["error"] and "cycle 3" in err["error"]
        crash = recs[(seed, "1")]
        assert crash["status"] == "crashed" and crash["signal"] == "SIGSEGV" and crash["cycles_done"] == 2
    md = (out / "summary.md").read_text()
    assert "2 completed, 4 not" in md and "## Jobs that did not complete" in md and "SIGSEGV" in md
    assert "failed 4" in capsys.readouterr().err


def test_two_versions_of_one_controller_fmu_keep_their_own_results(fmus, tmp_path):
    """Our PSSC and a retuned build of it (same model name and modules, other beta) alternate on one
    worker: each job gets a process without the other version, and gives what a fresh `run` gives."""
    import shutil

    from cosim.tools.build import build_variant

    variant = build_variant("PSSC", tmp_path / "variant", {"beta_CA50": -0.2})
    retuned = shutil.copy(variant, tmp_path / "PSSC_beta02.fmu")
    path = _file(tmp_path, fmus, f'scenarios = ["fig2"]\ncontrollers = ["{fmus / "PSSC.fmu"}", "{retuned}"]\n'
                                 'seeds = [1, 2]\ncycles = 12\n')
    out = tmp_path / "out"
    assert main(["campaign", str(path), "--out", str(out), "--workers", "1", "--fmus", str(fmus)]) == 0
    jobs = {(j.controller, j.seed): j for j in _jobs(path, fmus)}
    for seed in (1, 2):
        ours, other = (campaign.job_csv(out, jobs[(c, seed)]).read_bytes() for c in ("PSSC", "PSSC_beta02"))
        assert ours != other
    j = jobs[("PSSC_beta02", 1)]
    fresh = tmp_path / "fresh"
    done = subprocess.run([sys.executable, "-m", "cosim"] + j.run_args(fresh), capture_output=True, text=True,
                          cwd=ROOT)
    assert done.returncode == 0, done.stderr
    assert (fresh / "PSSC.csv").read_bytes() == campaign.job_csv(out, j).read_bytes()
