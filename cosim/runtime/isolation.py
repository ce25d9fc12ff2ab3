"""Fault isolation: FMUs run in a supervised worker process, never in the process that reports.

Every command that steps FMUs (``run``, ``paper``, ``regress``, ``campaign``,
``linearize``, ``demo``) hands the stepping to a :class:`Worker`: a child
process (``python -m cosim.runtime.isolation``) that imports our code, loads the FMU
binaries and runs :class:`Task` s one after another. The parent never loads an
FMU binary, so whatever an FMU does (segfault, abort, hang, heap corruption)
ends at most the worker, and the parent reports it:

- a **crash** (the worker dies): ``controller FMU VendorX.fmu crashed (SIGSEGV)
  in fmi2DoStep at cycle 30; results up to cycle 29 kept in …``;
- a **hang**: an FMI call that does not return within ``step_timeout`` seconds
  (``--step-timeout``, default 60, 0 = no limit; any FMI call, instantiation
  included): the worker is killed and the message names the FMU, the call and
  the cycle;
- **Ctrl-C** (SIGINT reaches only the parent: the worker has its own
  session): the parent sets the heartbeat's ``stop`` flag; the master ends
  the run at the next cycle boundary, closes its files and writes its
  metadata. A worker that does not answer within :data:`INTERRUPT_GRACE` s
  (a hung call, or a task without cycles) is killed. Every row written is
  kept and the command exits 130.

The worker publishes where it is in a :class:`cosim.fmi.heartbeat.Heartbeat` in
shared memory (a mapped temporary file): the FMU (by role), the FMI call,
the cycle in progress and the last cycle written; the parent reads it only
when it has to (each ``POLL`` interval for the hang check, and after a death).
No per-call message crosses a pipe: one JSON line carries each task to the
worker and one its outcome back. After a crash or hang the parent completes
the job's metadata JSON (``completed: false``, ``error``, ``signal``,
``cycles_done``, ``fault``).

Reuse. A worker keeps what it loaded (the extracted FMUs of
:func:`cosim.fmi.fmu_io.extracted`, imported modules) for the next task, which
gets fresh FMU instances. A pythonfmu FMU runs inside the worker's Python,
and two FMUs that bundle a module of one name share the first one imported
(``sys.modules``). So :meth:`Worker.can_run` refuses a task that needs a
different version of an FMU the worker loaded (same model identifier,
another SHA-256) or an FMU bundling a Python module of a name the worker
already imported from different files; such a task gets a fresh worker. A
worker whose task did not complete is replaced too (an FMU that failed may
have corrupted the process).

The process itself, its pipes, heartbeat, stderr capture, private temporary
folder and end-with-parent, is a :class:`cosim.runtime.supervisor.Child`
(POSIX only: Linux, macOS).
"""
from __future__ import annotations

import importlib
import json
import signal
import sys
import time
import traceback
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Dict, FrozenSet, Mapping, Optional, Sequence, Tuple

from cosim.fmi import heartbeat
from cosim.fmi.fmu_io import FMUError, sha256
from cosim.runtime.exits import EXIT_CODES, EXIT_FAIL, classify
from cosim.runtime import tasks
from cosim.runtime.supervisor import TIMEOUT, Channel, Child, signal_name

#: seconds an FMI call may take before the worker counts as hung (``--step-timeout``); 0 = no limit
DEFAULT_STEP_TIMEOUT = 60.0
#: seconds a worker gets to close its files after Ctrl-C before it is killed
INTERRUPT_GRACE = 5.0
#: seconds between two looks at the heartbeat of a busy worker (at most; shorter for short timeouts)
POLL = 0.25
#: modules a new worker imports while the parent prepares (the master job's, see cosim.runtime.jobs)
PRELOAD = ("cosim.runtime.jobs",)


@dataclass
class Task:
    """One unit of work: ``function``, a registered task (:func:`cosim.runtime.tasks.task`), called in the
    worker with keyword arguments ``kwargs``.

    ``kwargs`` and the return value must be JSON-able. ``fmus`` (role -> FMU
    path) names the FMUs for fault messages and decides worker reuse; ``csv``
    is the result file the task streams and ``meta`` the metadata JSON the
    parent completes if the worker dies.
    """

    function: Callable[..., Any]
    kwargs: Dict[str, Any] = field(default_factory=dict)
    fmus: Dict[str, str] = field(default_factory=dict)
    csv: Optional[str] = None
    meta: Optional[str] = None
    step_timeout: float = DEFAULT_STEP_TIMEOUT


@dataclass
class Outcome:
    """What became of a task. ``status``: completed, failed (an FMU call failed, or an internal error),
    unusable (bad input), crashed, timeout, interrupted; ``exit_code`` as :data:`EXIT_CODES`."""

    status: str
    exit_code: int
    value: Any = None  # the function's return value (completed)
    error: Optional[str] = None
    signal: Optional[str] = None  # crashed: the signal that ended the worker, e.g. "SIGSEGV"
    fmu: Optional[str] = None  # crashed/timeout: role of the FMU in the call (plant, controller)
    call: Optional[str] = None  # crashed/timeout: the FMI call
    cycle: Optional[int] = None  # crashed/timeout: the cycle in progress (0: initialization)
    cycles_done: Optional[int] = None  # crashed/timeout/interrupted: the last cycle written
    seconds: float = 0.0
    stderr: str = ""  # the worker's stderr during the task, when captured (tail)
    worker: Optional[int] = None  # process id of the worker that ran it

    @property
    def ok(self) -> bool:
        return self.status == "completed"


class TaskError(FMUError):
    """A task or job that did not complete (exit 1: a failing FMU); ``outcome`` says how."""

    def __init__(self, outcome):
        super().__init__(outcome.error or outcome.status)
        self.outcome = outcome
        self.status = 3


def require_completed(outcome):
    """``outcome`` (an :class:`Outcome` or a :class:`cosim.runtime.jobs.JobResult`) if it completed; else the
    exception the CLI maps to its exit status: ValueError for unusable input (2), KeyboardInterrupt
    (130), :class:`TaskError` (1)."""
    if outcome.status == "completed":
        return outcome
    if outcome.status == "unusable":
        raise ValueError(outcome.error)
    if outcome.status == "interrupted":
        raise KeyboardInterrupt
    raise TaskError(outcome)


# -- which FMU versions a worker may share ----------------------------------------------------
@dataclass(frozen=True)
class FMUVersion:
    """What a worker loads with an FMU: its identity and the Python modules it bundles."""

    path: str
    sha256: str
    model_identifier: str
    modules: FrozenSet[Tuple[str, Tuple[Tuple[str, int, int], ...]]]  # (name, ((file, crc32, size), ...))

    def conflicts(self, other: "FMUVersion") -> Optional[str]:
        """Why ``other`` must not share a process with this FMU, or None: another version of one model
        identifier, or a bundled Python module of the same name with a file of the same name that differs."""
        if self.sha256 == other.sha256:
            return None
        if self.model_identifier == other.model_identifier:
            return f"another version of {self.model_identifier} ({Path(self.path).name})"
        mine = {name: {f: (crc, size) for f, crc, size in files} for name, files in self.modules}
        clash = sorted(name for name, files in other.modules if name in mine
                       and any(mine[name].get(f, (crc, size)) != (crc, size) for f, crc, size in files))
        if clash:
            return f"Python module(s) {', '.join(clash)} of other content than {Path(self.path).name}'s"
        return None


_VERSIONS: Dict[Tuple[str, int, int], FMUVersion] = {}


def fmu_version(path) -> FMUVersion:
    """The :class:`FMUVersion` of an FMU file (cached per file version; reads the zip, loads nothing)."""
    path = Path(path)
    st = path.stat()
    key = (str(path.resolve()), st.st_mtime_ns, st.st_size)
    if key not in _VERSIONS:
        from cosim.fmi.fmu_io import parse_description

        md = parse_description(path)
        ident = (md.coSimulation.modelIdentifier if md.coSimulation is not None else md.modelName) or md.modelName
        modules: Dict[str, list] = {}
        with zipfile.ZipFile(path) as z:
            for info in z.infolist():
                rest = info.filename[len("resources/"):] if info.filename.startswith("resources/") else None
                if not rest or info.is_dir() or "__pycache__" in rest:
                    continue
                top, _, sub = rest.partition("/")
                name = top[:-3] if not sub and top.endswith(".py") else top if sub else None
                if name is not None:
                    modules.setdefault(name, []).append((rest, info.CRC, info.file_size))
        py = {n: tuple(sorted(files)) for n, files in modules.items() if any(f.endswith(".py") for f, _, _ in files)}
        _VERSIONS[key] = FMUVersion(str(path), sha256(path), ident, frozenset(py.items()))
    return _VERSIONS[key]


# -- the parent's side ---------------------------------------------------------------------
class Worker:
    """A supervised worker process (see the module doc). ``capture``: keep its stderr out of the terminal
    (each outcome carries the task's part); else the worker writes to this process's stderr."""

    def __init__(self, *, capture: bool = False, preload: Sequence[str] = PRELOAD):
        # the worker's temporary files (extracted FMUs) live in child.tmp and go with it, even if it was killed
        self.child = Child("cosim.runtime.isolation", preload, stderr="capture" if capture else None,
                           heartbeat_shared=True)
        self.beat = self.child.beat
        self.loaded: Dict[str, FMUVersion] = {}  # sha256 -> version
        self.task: Optional[Task] = None
        self._job = 0
        self._started = self._since = 0.0
        self._seq = 0

    @property
    def tmp(self) -> str:
        """The worker's temporary folder (extracted FMUs); removed with it."""
        return self.child.tmp

    # -- reuse ----------------------------------------------------------------------------
    def conflict(self, task: Task) -> Optional[str]:
        """Why this worker cannot run ``task`` (an FMU version clash), or None."""
        for path in task.fmus.values():
            try:
                new = fmu_version(path)
            except Exception:  # an unreadable file: the task itself reports it
                continue
            for old in self.loaded.values():
                why = old.conflicts(new)
                if why:
                    return why
        return None

    def can_run(self, task: Task) -> bool:
        return self.alive and self.task is None and self.conflict(task) is None

    @property
    def alive(self) -> bool:
        return self.child.alive

    # -- one task -------------------------------------------------------------------------
    def submit(self, task: Task) -> None:
        """Start ``task`` (the worker must be idle); :meth:`poll` or :meth:`wait` for its outcome."""
        if self.task is not None:
            raise RuntimeError("worker is busy")
        self._job += 1
        self.beat.stop = 0
        self.task = task
        self._started = self._since = time.monotonic()
        self._seq = self.beat.seq
        name, module = tasks.reference(task.function)
        self.child.send({"job": self._job, "task": name, "module": module, "kwargs": task.kwargs})  # died: poll()

    def fileno(self) -> int:
        """The pipe the outcome arrives on (for select over several workers)."""
        return self.child.fileno()

    def poll(self, timeout: float = 0.0) -> Optional[Outcome]:
        """The task's outcome if it ended (waiting up to ``timeout`` s), else None; kills a hung worker."""
        if self.task is None:
            return None
        msg = self.child.read(max(0.0, timeout))
        if msg is None:  # its output ended: the worker died
            return self._finish(self._death())
        if msg != TIMEOUT:
            return self._finish(self._reply(msg))
        if not self.child.alive:
            return self._finish(self._death())
        now = time.monotonic()
        seq = self.beat.seq
        if seq != self._seq:
            self._seq, self._since = seq, now
        elif seq & 1 and self.task.step_timeout and now - self._since > self.task.step_timeout:
            self.child.kill()
            return self._finish(self._fault("timeout"))
        return None

    def wait(self) -> Outcome:
        """Block until the task ends (Ctrl-C: :meth:`interrupt`, then KeyboardInterrupt propagates)."""
        try:
            while True:
                outcome = self.poll(self.poll_interval())
                if outcome is not None:
                    return outcome
        except KeyboardInterrupt:
            self.interrupt()
            raise

    def stop(self) -> None:
        """Ask the running task to stop at the next cycle boundary (the heartbeat's ``stop`` flag)."""
        if self.task is not None:
            self.beat.stop = 1

    def interrupt(self, grace: float = INTERRUPT_GRACE) -> Optional[Outcome]:
        """Stop the running task, keeping what it wrote, and end the worker (see the module doc).

        Waits up to ``grace`` s for the worker to close its files, then kills it;
        returns the task's outcome (None if idle)."""
        self.stop()
        deadline = time.monotonic() + grace
        outcome = None
        while self.task is not None and outcome is None and time.monotonic() < deadline:
            try:
                outcome = self.poll(0.05)
            except KeyboardInterrupt:  # a second Ctrl-C: stop waiting
                break
        if self.task is not None and outcome is None:
            self.child.kill()
            outcome = self._finish(self._fault("interrupted"))
        self.close()
        return outcome

    def poll_interval(self) -> float:
        """How long to wait between two :meth:`poll` calls (a tenth of the step timeout, at most POLL)."""
        t = self.task.step_timeout if self.task is not None else 0
        return min(POLL, t / 10) if t else POLL

    # -- outcomes -------------------------------------------------------------------------
    def _reply(self, msg: Mapping[str, Any]) -> Outcome:
        status = msg.get("status", "failed")
        out = Outcome(status, EXIT_CODES.get(status, EXIT_FAIL), value=msg.get("value"), error=msg.get("error"))
        if status == "interrupted":
            out.cycles_done = int(self.beat.done)
            out.error = out.error or self._interrupted_message(out.cycles_done)
            self._complete_meta(out)
        return out

    def _death(self) -> Outcome:
        self.child.wait(5.0)
        return self._fault("crashed")

    def _fault(self, status: str) -> Outcome:
        """Outcome of a task whose worker crashed, hung or was killed on Ctrl-C, read from the heartbeat."""
        task = self.task
        rc = self.child.returncode
        role, call = heartbeat.decode(self.beat.where)
        in_call = bool(self.beat.seq & 1) and bool(call)
        cycle, done = int(self.beat.cycle), int(self.beat.done)
        path = task.fmus.get(role)
        fmu = f"{role} FMU {Path(path).name}" if path else f"{role} FMU"
        at = f" at cycle {cycle}" if cycle > 0 else " at initialization" if cycle == 0 else ""
        sig = None
        if status == "interrupted":
            out = Outcome(status, EXIT_CODES[status], error=self._interrupted_message(done))
        elif status == "timeout":
            out = Outcome(status, EXIT_CODES[status],
                          error=f"{fmu} did not return from {call} within {task.step_timeout:g} s{at} "
                                f"(--step-timeout); the worker was killed")
        else:
            sig = signal_name(rc)
            how = f"crashed ({sig})" if sig else f"ended the process (exit status {rc})"
            if in_call:
                error = f"{fmu} {how} in {call}{at}"
            elif call:
                error = f"the worker process {how.replace('ended the process', 'ended')}{at}, after {fmu} " \
                        f"returned from {call}"
            else:
                error = f"the worker process {how.replace('ended the process', 'ended')} before any FMI call"
            out = Outcome(status, EXIT_CODES[status], error=error, signal=sig)
        if status != "interrupted":
            out.fmu, out.call, out.cycle = (role if path else None), (call or None), (cycle if cycle >= 0 else None)
        out.cycles_done = done
        out.error += self._kept(done)
        self._complete_meta(out)
        return out

    def _interrupted_message(self, done: int) -> str:
        return "interrupted (Ctrl-C)" + self._kept(done)

    def _kept(self, done: int) -> str:
        csv = self.task.csv
        if not csv:
            return ""
        if done > 0:
            return f"; results up to cycle {done} kept in {csv}"
        return f"; no cycle completed ({csv} holds only its header)" if Path(csv).is_file() else "; no results written"

    def _complete_meta(self, out: Outcome) -> None:
        """Record in the task's metadata JSON what the worker could not (it died, hung or was interrupted)."""
        path = self.task.meta
        if not path:
            return
        path = Path(path)
        try:
            meta = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            meta = {"fmus": {role: {"path": p} for role, p in self.task.fmus.items()}}
        fault = {k: getattr(out, k) for k in ("fmu", "call", "cycle")} if out.status != "interrupted" else None
        if fault and out.fmu:
            fault["path"] = self.task.fmus.get(out.fmu)
        meta.update(completed=False, status=out.status, error=out.error, signal=out.signal,
                    cycles_done=out.cycles_done, fault=fault)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(meta, indent=2) + "\n", encoding="utf-8")
        tmp.replace(path)

    def _finish(self, out: Outcome) -> Outcome:
        task, self.task = self.task, None
        out.seconds = time.monotonic() - self._started
        out.worker = self.child.pid
        out.stderr = self.child.stderr_tail()
        if out.status == "completed":
            for p in task.fmus.values():
                try:
                    v = fmu_version(p)
                    self.loaded[v.sha256] = v
                except Exception:  # an unreadable file: nothing loaded from it
                    pass
        else:  # a failed FMU may have corrupted the process: never reuse it
            self.close()
        return out

    def close(self) -> None:
        """End the worker (idle: it exits when its input closes; busy: killed)."""
        if self.task is not None:
            self.child.kill()
        self.child.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def run_task(task: Task, *, capture: bool = False) -> Outcome:
    """Run one task in a fresh worker and return its :class:`Outcome`. Ctrl-C stops the worker
    (see :meth:`Worker.interrupt`) and re-raises KeyboardInterrupt."""
    with Worker(capture=capture) as worker:
        worker.submit(task)
        return worker.wait()


def call(function: Callable[..., Any], kwargs: Mapping[str, Any], fmus: Mapping[str, object], *, csv=None,
         step_timeout: float = DEFAULT_STEP_TIMEOUT) -> Any:
    """``function(**kwargs)`` in a fresh worker: its (JSON) return value, else :func:`require_completed`'s
    exception. ``function``: a registered task (:func:`cosim.runtime.tasks.task`). For commands other than
    closed-loop runs that step FMUs (``linearize``, ``demo``);
    ``fmus`` (role -> path) and ``csv`` (the file it streams) as for :class:`Task`."""
    task = Task(function, {k: _jsonable(v) for k, v in kwargs.items()},
                {role: str(p) for role, p in fmus.items()}, csv=str(csv) if csv else None,
                step_timeout=step_timeout)
    return require_completed(run_task(task)).value


def _jsonable(v):
    if isinstance(v, Path):
        return str(v)
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    return v


# -- the worker's side ---------------------------------------------------------------------
def _worker_main(argv: Sequence[str]) -> None:
    """``python -m cosim.runtime.isolation [MODULE ...]``: run tasks read from stdin (one JSON line each)."""
    from cosim.fmi import fmu_io

    channel = Channel()
    beat = channel.beat
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides (heartbeat.stop)
    try:
        for module in argv:  # only to be quicker: a task importing it reports a failure
            try:
                importlib.import_module(module)
            except ImportError:
                pass
        for msg in channel:
            beat.cycle, beat.done = -1, 0  # cycle -1: not published (yet); stop is the parent's to reset
            beat.job = int(msg["job"])
            try:
                fn = tasks.resolve(msg["task"], msg["module"])
                reply = {"status": "completed", "value": fn(**msg["kwargs"])}
            except KeyboardInterrupt:
                reply = {"status": "interrupted"}
            except BaseException as exc:  # reported to the parent, never raised in the worker
                status, error = classify(exc)
                reply = {"status": status, "error": error}
                if status == "failed" and error.startswith("internal error"):
                    traceback.print_exc()
            beat.job = 0
            channel.send(reply)
            if reply["status"] == "interrupted":
                break
    except KeyboardInterrupt:  # between tasks
        pass
    fmu_io.exit_process(0)


if __name__ == "__main__":
    _worker_main(sys.argv[1:])
