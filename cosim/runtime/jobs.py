"""The job runner: closed-loop co-simulation jobs in isolated worker processes.

A :class:`JobSpec` is one ``rcci-cosim run``: scenario, plant and controller
FMUs, output folder, step order, cycles, connection map, ``--set``
overrides, a seed override and the step timeout. It is the one description
of a run that ``run``, ``paper``, ``regress`` and ``campaign`` share
(:meth:`JobSpec.run_args`: the same run as command-line arguments). It is
plain data (JSON via :meth:`JobSpec.to_dict`, picklable) so that it can
travel to any worker.

:func:`run_jobs` runs a list of jobs on a local pool of ``workers``
:class:`cosim.runtime.isolation.Worker` processes and reports each
:class:`JobResult` as it finishes (``on_result``). A failed, crashed or hung
job is recorded and never stops the others; its worker is replaced. A worker
runs jobs one after another and reuses what it loaded for jobs with the same
FMU versions (fresh FMU instances per job); a job that needs another version
of an FMU it loaded goes to a fresh worker (see :mod:`cosim.runtime.isolation`).
:func:`run_job` is one job (``rcci-cosim run``). ``regress`` and ``campaign``
share this runner: a regression is a campaign compared against a baseline.
"""
from __future__ import annotations

import os
import sys
import time
from collections import deque
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence

from cosim.runtime.exits import EXIT_CODES
from cosim.runtime.tasks import task
from cosim.runtime.isolation import DEFAULT_STEP_TIMEOUT, INTERRUPT_GRACE, Outcome, Task, Worker

#: result statuses (see :class:`JobResult`)
STATUSES = ("completed", "failed", "unusable", "crashed", "timeout", "interrupted")


@dataclass
class JobSpec:
    """One closed-loop run (the arguments of ``rcci-cosim run``; paths as strings)."""

    scenario: str  # name in models/scenarios/ or a .toml path
    plant: str  # FMU path
    controller: str  # FMU path
    out: Optional[str] = None  # output folder (a campaign's job: given when it runs)
    order: Optional[str] = None  # default: the scenario's, else gauss-seidel
    cycles: Optional[int] = None  # default: the scenario's
    map: Optional[str] = None  # connection map (TOML) path
    set: List[str] = field(default_factory=list)  # --set FMU.NAME=VALUE overrides
    seed: Optional[int] = None  # overrides the scenario's seed
    step_timeout: float = DEFAULT_STEP_TIMEOUT  # s per FMI call, 0 = no limit
    strict: bool = False  # a scenario [plant]/[controller] key the FMU lacks is an error, not a warning
    preview: Optional[int] = None  # --preview K: the controller's preview cycles (default: its horizon)
    stem: Optional[str] = None  # file stem of the results (default: the controller's model name)
    progress: Optional[bool] = None  # progress bar (default: on a terminal, after 2 s)
    #: our native controller's variant (cosim.tools.build.ControllerFMU.variant), recorded in the metadata
    controller_variant: Optional[Dict[str, Any]] = None

    def __post_init__(self):
        for name in ("scenario", "plant", "controller", "out", "map"):
            value = getattr(self, name)
            if isinstance(value, Path):
                setattr(self, name, str(value))
        self.set = [str(s) for s in self.set or ()]

    def to_dict(self) -> Dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: Dict[str, Any]) -> "JobSpec":
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"job spec: unknown key(s) {', '.join(unknown)}")
        return cls(**d)

    def run_args(self, out=None) -> List[str]:
        """The ``rcci-cosim`` arguments that make this run (into ``out``, default the spec's own folder)."""
        if self.seed is not None:
            raise ValueError("job spec: a seed override has no `rcci-cosim run` option (use --set plant.seed=S)")
        args = ["run", self.scenario, "--plant", self.plant, "--controller", self.controller]
        for option, value in (("--order", self.order), ("--cycles", self.cycles), ("--map", self.map),
                              ("--preview", self.preview)):
            if value is not None:
                args += [option, str(value)]
        for item in self.set:
            args += ["--set", item]
        if self.strict:
            args.append("--strict")
        if self.step_timeout != DEFAULT_STEP_TIMEOUT:
            args += ["--step-timeout", f"{self.step_timeout:g}"]
        return args + ["--out", str(out if out is not None else self.out)]

    def files(self) -> Dict[str, Path]:
        """The CSV and metadata paths the job writes (reads the controller's model description only)."""
        stem = self.stem
        if stem is None:
            from cosim.fmi.fmu_io import parse_description

            stem = parse_description(self.controller).modelName
        out = Path(self.out)
        return {"csv": out / f"{stem}.csv", "meta": out / f"{stem}.json"}


@dataclass
class JobResult:
    """What became of a job.

    ``status``: completed; failed (an FMU call returned discard/error/fatal, or
    a non-finite output); crashed (the worker died: ``signal``); timeout (an FMI
    call hung); unusable (bad input: exit 2); interrupted (Ctrl-C).
    ``run``: the master's summary (plant, controller, order, seconds, ...) when
    it ran to the end.
    """

    spec: JobSpec
    status: str
    exit_code: int
    error: Optional[str] = None
    csv: Optional[str] = None
    meta: Optional[str] = None
    cycles_done: int = 0
    wall_seconds: float = 0.0
    signal: Optional[str] = None
    run: Dict[str, Any] = field(default_factory=dict)
    stderr: str = ""
    worker: Optional[int] = None  # process id of the worker that ran it

    @property
    def ok(self) -> bool:
        return self.status == "completed"

    def to_dict(self) -> Dict[str, Any]:
        d = asdict(self)
        d["spec"] = self.spec.to_dict()
        return d


# -- in the worker --------------------------------------------------------------------------
@task("job")
def execute(**spec) -> Dict[str, Any]:
    """Run one job (a :meth:`JobSpec.to_dict`) with :func:`cosim.loop.master.run`; runs in a worker.

    Returns the run's summary; a failing FMU gives ``{"failed": ...}`` with the
    error and the rows kept. Unusable input raises (the worker reports it).
    """
    from cosim.loop import master
    from cosim.loop.plan import make_plan
    from cosim.loop.scenario import load_map, load_scenario, parse_overrides

    job = JobSpec.from_dict(spec)
    scenario = load_scenario(job.scenario)
    if job.seed is not None:
        scenario.seed = int(job.seed)
    cmap = load_map(job.map) if job.map else None
    run_plan = make_plan(job.plant, job.controller, scenario, order=job.order, cmap=cmap,
                         overrides=parse_overrides(job.set), cycles=job.cycles, strict=job.strict,
                         preview=job.preview, controller_variant=job.controller_variant)
    for line in run_plan.warnings:
        print(line, file=sys.stderr)
    try:
        r = master.execute(run_plan, job.out, stem=job.stem, progress=job.progress)
    except master.CosimError as exc:
        r = exc.result
        return {"failed": str(exc), "cycles_done": r.cycles_done if r else 0,
                "csv": str(r.csv) if r else None, "meta": str(r.meta) if r else None}
    return {"csv": str(r.csv), "meta": str(r.meta), "timing": str(r.timing) if r.timing else None,
            "cycles": r.cycles, "cycles_done": r.cycles_done, "scenario": r.scenario, "plant": r.plant,
            "controller": r.controller, "order": r.order, "seconds": r.seconds, "loop_seconds": r.loop_seconds,
            "metrics": r.metrics}


# -- in the parent ----------------------------------------------------------------------------
def task_for(spec: JobSpec) -> Task:
    try:
        files = {k: str(v) for k, v in spec.files().items()}
    except Exception:  # an unreadable controller: the job reports it
        files = {"csv": None, "meta": None}
    return Task(execute, spec.to_dict(), {"plant": spec.plant, "controller": spec.controller},
                csv=files["csv"], meta=files["meta"], step_timeout=float(spec.step_timeout or 0))


def result_of(spec: JobSpec, outcome: Outcome, task: Optional[Task] = None) -> JobResult:
    """The :class:`JobResult` of a job from its worker's :class:`cosim.runtime.isolation.Outcome`."""
    task = task or task_for(spec)
    res = JobResult(spec, outcome.status, outcome.exit_code, outcome.error, task.csv, task.meta,
                    outcome.cycles_done or 0, outcome.seconds, outcome.signal, stderr=outcome.stderr,
                    worker=outcome.worker)
    value = outcome.value if isinstance(outcome.value, dict) else {}
    if outcome.ok and "failed" in value:
        res.status, res.exit_code, res.error = "failed", EXIT_CODES["failed"], value["failed"]
    elif outcome.ok:
        res.run = value
    res.cycles_done = int(value.get("cycles_done", res.cycles_done) or 0)
    res.csv, res.meta = value.get("csv") or res.csv, value.get("meta") or res.meta
    return res


def default_workers() -> int:
    """Local pool size when none is given: the cores, at most 4."""
    return max(1, min(4, os.cpu_count() or 1))


def run_job(spec: JobSpec, *, capture: bool = False) -> JobResult:
    """One job in a fresh worker (``rcci-cosim run``). Ctrl-C stops the worker, keeping every row, and
    returns the result with status interrupted (exit code 130)."""
    done: List[JobResult] = []
    try:
        return run_jobs([spec], workers=1, capture=capture, on_result=done.append)[0]
    except KeyboardInterrupt:
        if done:
            return done[0]
        raise


def run_jobs(specs: Sequence[JobSpec], *, workers: int = 1, on_result: Optional[Callable[[JobResult], None]] = None,
             capture: bool = True) -> List[JobResult]:
    """Run every job on a pool of ``workers`` isolated worker processes; results in the order of ``specs``.

    ``on_result`` is called with each result as it finishes. No job stops the
    others. Ctrl-C stops the running jobs (keeping their rows; reported as
    interrupted), starts no more and re-raises KeyboardInterrupt.
    ``capture``: the workers' stderr goes into each result instead of the terminal.
    """
    pending = deque(range(len(specs)))
    tasks = [task_for(s) for s in specs]
    results: List[Optional[JobResult]] = [None] * len(specs)
    slots: List[Optional[Worker]] = [None] * max(1, min(int(workers), len(specs) or 1))
    running: Dict[int, int] = {}  # slot -> job index

    def report(i: int, outcome: Outcome) -> None:
        results[i] = result_of(specs[i], outcome, tasks[i])
        if on_result is not None:
            on_result(results[i])

    def start(slot: int) -> None:
        w = slots[slot]
        pick = next((i for i in pending if w is not None and w.can_run(tasks[i])), None)
        if pick is None:
            if w is not None:
                w.close()
            w = slots[slot] = Worker(capture=capture)
            pick = pending[0]
        pending.remove(pick)
        w.submit(tasks[pick])
        running[slot] = pick

    try:
        while pending or running:
            for slot in range(len(slots)):
                if slot not in running and pending:
                    start(slot)
            interval = min((slots[s].poll_interval() for s in running), default=0.25)
            _wait_any([slots[s] for s in running], interval)
            for slot in list(running):
                outcome = slots[slot].poll(0)
                if outcome is not None:
                    report(running.pop(slot), outcome)
    except KeyboardInterrupt:
        for slot in running:
            slots[slot].stop()
        deadline = time.monotonic() + INTERRUPT_GRACE
        for slot, i in list(running.items()):
            outcome = slots[slot].interrupt(max(0.0, deadline - time.monotonic()))
            if outcome is not None:
                report(i, outcome)
        raise
    finally:
        for w in slots:
            if w is not None:
                w.close()
    return results  # type: ignore[return-value]


def _wait_any(workers: Sequence[Worker], timeout: float) -> None:
    """Sleep until one of the workers has something to say, or ``timeout`` s."""
    import select

    if workers:
        select.select([w.fileno() for w in workers], [], [], timeout)
    else:
        time.sleep(0)
