"""The job runner (cosim/runtime/jobs.py) on isolated workers (cosim/runtime/isolation.py): every job ends with a result,
a crashing job stops no other, workers are reused only for the same FMU versions, and reuse changes
no result byte."""
from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import pytest

from cosim.runtime.isolation import FMUVersion, fmu_version
from cosim.runtime.jobs import JobSpec, run_job, run_jobs
from fault_fmu import build_fault_fmu

pytestmark = pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None,
                                reason="the fault FMUs need a C compiler")


@pytest.fixture(scope="module")
def faults(tmp_path_factory):
    """fault name -> a FaultController.fmu that faults at cycle 12 (each in its own folder)."""
    root = tmp_path_factory.mktemp("faults")
    return {f: build_fault_fmu(root / f, f, 12) for f in ("none", "segfault", "error", "hang")}


def _spec(plant, controller, out, **kw):
    return JobSpec("fig2", str(plant), str(controller), str(out), cycles=kw.pop("cycles", 20), **kw)


def test_a_crashing_job_stops_no_other_and_each_result_is_reported(plant_fmu, built, faults, tmp_path):
    specs = [_spec(plant_fmu, faults["segfault"], tmp_path / "segv"),
             _spec(plant_fmu, built("PSSC"), tmp_path / "pssc"),
             _spec(plant_fmu, faults["error"], tmp_path / "err"),
             _spec(plant_fmu, faults["hang"], tmp_path / "hang", step_timeout=1.5),
             _spec(plant_fmu, faults["none"], tmp_path / "none")]
    seen = []
    results = run_jobs(specs, workers=2, on_result=seen.append)
    assert sorted(id(r) for r in seen) == sorted(id(r) for r in results)  # each reported once, as it finished
    by = {r.spec.out.rsplit("/", 1)[-1]: r for r in results}
    assert [r.spec for r in results] == specs
    assert (by["segv"].status, by["segv"].signal, by["segv"].exit_code, by["segv"].cycles_done) == \
        ("crashed", "SIGSEGV", 1, 11)
    assert "in fmi2DoStep at cycle 12" in by["segv"].error
    assert (by["err"].status, by["err"].cycles_done) == ("failed", 11) and "returned ERROR" in by["err"].error
    assert (by["hang"].status, by["hang"].cycles_done) == ("timeout", 11)
    assert "did not return from fmi2DoStep within 1.5 s at cycle 12" in by["hang"].error
    for name in ("pssc", "none"):
        assert by[name].ok and by[name].cycles_done == 20, by[name].error
        assert by[name].run["cycles_done"] == 20
    # the crashed job's metadata was completed by the parent
    meta = json.loads(open(by["segv"].meta).read())
    assert (meta["completed"], meta["signal"], meta["cycles_done"], meta["fault"]["call"]) == \
        (False, "SIGSEGV", 11, "fmi2DoStep")
    assert len(open(by["segv"].csv).read().splitlines()) == 1 + 11  # header + the rows before the fault


def test_a_worker_is_reused_for_the_same_fmus_and_reuse_changes_nothing(plant_fmu, built, tmp_path):
    specs = [_spec(plant_fmu, built("PSSC"), tmp_path / f"r{i}", cycles=30, set=["plant.cv_CA50=1.0"])
             for i in range(2)]
    results = run_jobs(specs, workers=1)
    assert all(r.ok for r in results), [r.error for r in results]
    assert results[0].worker == results[1].worker  # one process ran both
    fresh = run_job(_spec(plant_fmu, built("PSSC"), tmp_path / "fresh", cycles=30, set=["plant.cv_CA50=1.0"]))
    assert fresh.worker != results[0].worker
    data = {open(r.csv, "rb").read() for r in (*results, fresh)}
    assert len(data) == 1  # byte-identical: the second job in a reused worker equals a fresh process


def test_another_version_of_a_loaded_fmu_gets_a_fresh_worker(plant_fmu, faults, tmp_path):
    other = build_fault_fmu(tmp_path / "v2", "none", 13)  # same model identifier, another SHA-256
    assert fmu_version(other).conflicts(fmu_version(faults["none"]))
    specs = [_spec(plant_fmu, faults["none"], tmp_path / "a"), _spec(plant_fmu, other, tmp_path / "b"),
             _spec(plant_fmu, faults["none"], tmp_path / "c")]
    results = run_jobs(specs, workers=1)
    assert all(r.ok for r in results)
    a, b, c = (r.worker for r in results)
    assert a == c != b  # the worker takes the next job it can run, then a fresh one takes the other version


def test_python_modules_of_the_same_name_and_other_content_conflict():
    a = FMUVersion("a.fmu", "1", "A", frozenset({("fmu_common", (("fmu_common/x.py", 1, 10),))}))
    b = FMUVersion("b.fmu", "2", "B", frozenset({("fmu_common", (("fmu_common/x.py", 2, 10),))}))
    c = FMUVersion("c.fmu", "3", "C", frozenset({("fmu_common", (("fmu_common/x.py", 1, 10),)),
                                                  ("other", (("other.py", 5, 1),))}))
    assert "fmu_common" in a.conflicts(b)
    assert a.conflicts(c) is None  # the same files: sharing the module is harmless


def test_our_fmus_of_one_build_share_a_worker(plant_fmu, built):
    versions = [fmu_version(p) for p in (plant_fmu, built("PSSC"), built("DSMC"))]
    assert not any(a.conflicts(b) for a in versions for b in versions)


def test_an_unusable_job_is_exit_2_and_the_next_job_runs(plant_fmu, built, tmp_path):
    specs = [_spec(plant_fmu, built("PSSC"), tmp_path / "bad", set=["controller.no_such=1"]),
             _spec(plant_fmu, built("PSSC"), tmp_path / "good", cycles=5)]
    t = time.monotonic()
    bad, good = run_jobs(specs, workers=1)
    assert (bad.status, bad.exit_code) == ("unusable", 2) and "no_such" in bad.error
    assert good.ok and good.cycles_done == 5
    assert time.monotonic() - t < 60


def test_a_killed_worker_leaves_no_extracted_fmus_behind(plant_fmu, faults, tmp_path):
    from cosim.runtime.isolation import Worker
    from cosim.runtime.jobs import task_for

    worker = Worker()
    worker.submit(task_for(_spec(plant_fmu, faults["segfault"], tmp_path / "segv")))
    outcome = worker.wait()
    assert outcome.status == "crashed"
    assert not Path(worker.tmp).exists()  # the plant FMU was extracted there
