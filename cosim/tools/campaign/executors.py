"""Where a campaign's jobs run: the job runner's local pool, or Dask (each job in a Dask worker's isolated worker)."""
from __future__ import annotations

import threading
from pathlib import Path
from typing import Callable, Dict, Mapping, Optional, Sequence, Tuple

from cosim.runtime.exits import EXIT_CODES
from cosim.tools.campaign.expand import Job
from cosim.tools.campaign.store import job_dir

#: on_result(job, record): the job's result record (:func:`record_of`)
OnResult = Callable[[Job, Dict[str, object]], None]


def _worker_cache() -> Path:
    """The folder where a Dask worker keeps the FMUs and files it was sent, by SHA-256."""
    import os
    import tempfile

    return Path(os.environ.get("RCCI_COSIM_CACHE") or Path(tempfile.gettempdir()) / f"rcci-cosim-cache-{os.getuid()}")


def _materialize(sha: str, name: str, data: bytes) -> Path:
    """``data`` as ``<cache>/<sha>/<name>`` (written once per worker machine; checked against ``sha``)."""
    import os

    from cosim.fmi.fmu_io import sha256

    path = _worker_cache() / sha / name
    if not path.is_file():
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{name}.{os.getpid()}.tmp")
        tmp.write_bytes(data)
        if sha256(tmp) != sha:
            tmp.unlink()
            raise ValueError(f"{name}: the bytes received do not have SHA-256 {sha}")
        tmp.replace(path)
    return path


def _dask_files(jobs: Sequence[Job]) -> Dict[Path, Tuple[str, str]]:
    """Every file the jobs need on a worker: local path -> (SHA-256, file name)."""
    from cosim.fmi.fmu_io import sha256

    files: Dict[Path, Tuple[str, str]] = {}
    for j in jobs:
        for p in (j.run.scenario, j.run.plant, j.run.controller, j.run.map):
            if p is not None and Path(p) not in files:
                files[Path(p)] = (sha256(p), Path(p).name)
    return files


def _dask_task(job: Job, files: Mapping[str, Tuple[str, str, bytes]],
               step_timeout: Optional[float] = None) -> Tuple[Dict[str, object], Dict[str, bytes]]:
    """Run one job on a Dask worker: the files it was sent are cached there by SHA-256, the job
    runs in the worker's isolated child process (:mod:`cosim.runtime.jobs`) into a scratch folder, and
    the record and every file the run wrote come back to the client."""
    import dataclasses
    import tempfile

    local = {role: _materialize(*spec) for role, spec in files.items()}
    run = dataclasses.replace(job.run, scenario=str(local["scenario"]), plant=str(local["plant"]),
                              controller=str(local["controller"]),
                              map=str(local["map"]) if "map" in local else None)
    job = dataclasses.replace(job, run=run)
    with tempfile.TemporaryDirectory(prefix=f"rcci-{job.id}-") as tmp:
        record = _execute_here(job, Path(tmp), step_timeout)
        written = {p.name: p.read_bytes() for p in Path(tmp).iterdir() if p.is_file()}
    return record, written


def _run_dask(todo: Sequence[Job], out: Path, address: str, workers: Optional[int], on_result: OnResult,
              step_timeout: Optional[float] = None) -> None:
    """Every job as one Dask task (``address``: a scheduler, or ``local`` for a LocalCluster of
    ``workers`` processes with one thread each). The FMUs, scenario and map files are
    scattered once and reach the workers through Dask, never through a shared path."""
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise RuntimeError("--dask needs the distributed package: pip install 'rcci-cosim[dask]'") from None
    from cosim.runtime.jobs import default_workers

    cluster = None
    if address == "local":
        import logging

        cluster = LocalCluster(n_workers=workers or default_workers(), threads_per_worker=1, processes=True,
                               dashboard_address=None, silence_logs=logging.ERROR)
    client = Client(cluster or address)
    try:
        blobs = {p: (sha, name, client.scatter(p.read_bytes(), hash=False))
                 for p, (sha, name) in _dask_files(todo).items()}
        futures = {}
        for j in todo:
            roles = {"scenario": j.run.scenario, "plant": j.run.plant, "controller": j.run.controller,
                     "map": j.run.map}
            futures[client.submit(_dask_task, j, {r: blobs[Path(p)] for r, p in roles.items() if p is not None},
                                  step_timeout, key=f"rcci-cosim-job-{j.id}", pure=False, retries=0)] = j
        for fut in as_completed(futures):
            job = futures[fut]
            try:
                record, written = fut.result()
            except Exception as exc:  # the worker died or the task raised: recorded, never fatal
                record, written = {"status": "failed", "exit_code": EXIT_CODES["failed"], "error": f"Dask task: {exc!r}",
                                   "cycles_done": 0, "wall_s": None, "csv": None}, {}
            d = job_dir(out, job)
            d.mkdir(parents=True, exist_ok=True)
            for name, data in written.items():
                (d / name).write_bytes(data)
            on_result(job, record)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def job_spec(job: Job, out_dir: Path, step_timeout: Optional[float] = None):
    """The job's run (a :class:`cosim.runtime.jobs.JobSpec`) into ``out_dir``, with ``step_timeout`` if given."""
    import dataclasses

    spec = dataclasses.replace(job.run, out=str(out_dir))
    if step_timeout is not None:
        spec.step_timeout = float(step_timeout)
    return spec


def record_of(result) -> Dict[str, object]:
    """A job's ``result.json`` from the runner's :class:`cosim.runtime.jobs.JobResult`: status, exit code,
    error, signal, result CSV (file name), cycles done, wall time of the job in its worker
    [s], of the co-simulation itself (``cosim_s``: instantiation, initialization, cycles) and
    of its cycle loop alone (``loop_s``)."""
    return {"status": result.status, "exit_code": result.exit_code, "error": result.error, "signal": result.signal,
            "csv": Path(result.csv).name if result.csv else None, "cycles_done": result.cycles_done,
            "wall_s": round(result.wall_seconds, 4), "cosim_s": result.run.get("seconds"),
            "loop_s": result.run.get("loop_seconds")}


def _run_local(todo: Sequence[Job], out: Path, workers: Optional[int], on_result: OnResult,
               step_timeout: Optional[float] = None) -> None:
    """The local pool of the job runner (:func:`cosim.runtime.jobs.run_jobs`), ``workers`` isolated processes."""
    from cosim.runtime.jobs import default_workers, run_jobs

    specs = [job_spec(j, job_dir(out, j), step_timeout) for j in todo]
    by_out = {s.out: j for s, j in zip(specs, todo)}
    run_jobs(specs, workers=workers or default_workers(),
             on_result=lambda r: on_result(by_out[r.spec.out], record_of(r)))


#: per thread of a Dask worker, the isolated worker process it keeps for its jobs (``.worker``)
_ISOLATED = threading.local()


def _execute_here(job: Job, out_dir: Path, step_timeout: Optional[float] = None) -> Dict[str, object]:
    """Run one job in this process's isolated worker (:class:`cosim.runtime.isolation.Worker`), reused for
    the next job while it is alive and holds no other version of the job's FMUs (the runner's
    rule, :meth:`~cosim.runtime.isolation.Worker.can_run`); a fresh one otherwise. One per thread, so a
    Dask worker with several threads runs one job per thread. A crashing or hanging
    FMU ends only that worker and comes back as the job's record."""
    from cosim.runtime.isolation import Worker
    from cosim.runtime.jobs import result_of, task_for

    spec = job_spec(job, out_dir, step_timeout)
    task = task_for(spec)
    worker = getattr(_ISOLATED, "worker", None)
    if worker is None or not worker.can_run(task):
        if worker is not None:
            worker.close()
        worker = _ISOLATED.worker = Worker(capture=True)
    worker.submit(task)
    return record_of(result_of(spec, worker.wait(), task))
