"""One supervised child process, for everything that loads FMU binaries away from the process that reports.

The parent's side is :class:`Child`: ``python -m MODULE ARGS`` with one JSON
message per line each way (the parent's on the child's stdin, the child's on
its stdout), its stderr inherited, captured (:meth:`Child.stderr_tail`) or
appended to a log file, a private temporary folder (``TMPDIR``, removed with
the child even if it was killed), one BLAS/OpenMP thread, and its own session,
so that Ctrl-C reaches only the parent and :meth:`Child.kill` ends the child
with everything it started. Optionally a :class:`cosim.fmi.heartbeat.Heartbeat`
in memory shared with the child (``heartbeat=True``): where the child is (FMU,
FMI call, cycle) without a message per call.

The child's side is :class:`Channel`: it ends the child when the parent dies
(:func:`end_with_parent`), keeps stdout for the messages (what FMUs print goes
to stderr) and installs the shared heartbeat.

Used by the job runner's workers (:mod:`cosim.runtime.isolation`) and by the
children of ``rcci-cosim fuzz`` (:mod:`cosim.tools.fuzz.session`). POSIX only.
"""
from __future__ import annotations

import json
import mmap
import os
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import weakref
from pathlib import Path
from typing import Any, Dict, Iterator, Optional, Sequence, Union

from cosim.fmi import heartbeat

#: one BLAS/OpenMP thread per child: deterministic results, no oversubscription of the cores
CHILD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
#: environment variable that tells a child the process id of the process that started it
PARENT_ENV = "RCCI_WORKER_PARENT"
#: environment variable that tells a child the file descriptor of its shared heartbeat
HEARTBEAT_ENV = "RCCI_WORKER_HEARTBEAT_FD"
#: seconds between two looks of a child at whether the process that started it still lives
PARENT_WATCH = 0.5
#: what :meth:`Child.read` returns when no message came in time
TIMEOUT = "timeout"


def signal_name(returncode: Optional[int]) -> Optional[str]:
    """The signal that ended a process (``SIGSEGV``, or ``signal N``), None if it exited or still runs."""
    if returncode is None or returncode >= 0:
        return None
    try:
        return signal.Signals(-returncode).name
    except ValueError:
        return f"signal {-returncode}"


class Child:
    """A supervised child process running ``python -m module *args`` (see the module doc).

    ``stderr``: None (this process's stderr), ``"capture"`` (kept for :meth:`stderr_tail`)
    or the path of a log file it is appended to.
    """

    def __init__(self, module: str, args: Sequence[str] = (), *, stderr: Union[None, str, Path] = None,
                 heartbeat_shared: bool = False):
        self._log = None
        if stderr == "capture":
            self._log = tempfile.TemporaryFile(prefix="rcci_worker_err_")
        elif stderr is not None:
            self._log = open(stderr, "ab")
        self._captured = stderr == "capture"
        self._log_pos = 0
        self.beat: Optional[heartbeat.Heartbeat] = None
        self.tmp = tempfile.mkdtemp(prefix="rcci_worker_")
        self._cleanup = weakref.finalize(self, shutil.rmtree, self.tmp, True)
        package_root = str(Path(__file__).resolve().parents[2])
        env = dict(os.environ, **CHILD_ENV, TMPDIR=self.tmp)
        env[PARENT_ENV] = str(os.getpid())  # the child ends when this process dies (end_with_parent)
        env["PYTHONPATH"] = os.pathsep.join([package_root] + [p for p in [env.get("PYTHONPATH")] if p])
        fds = ()
        if heartbeat_shared:
            self._hb_file = tempfile.TemporaryFile(prefix="rcci_heartbeat_")
            self._hb_file.truncate(heartbeat.SIZE)
            self._mm = mmap.mmap(self._hb_file.fileno(), heartbeat.SIZE)
            self.beat = heartbeat.Heartbeat.from_buffer(self._mm)
            fds = (self._hb_file.fileno(),)
            env[HEARTBEAT_ENV] = str(fds[0])
        self.proc = subprocess.Popen([sys.executable, "-m", module, *args], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=self._log, pass_fds=fds,
                                     start_new_session=True, env=env)
        self._buf = b""

    @property
    def pid(self) -> int:
        return self.proc.pid

    @property
    def alive(self) -> bool:
        return self.proc.poll() is None

    @property
    def returncode(self) -> Optional[int]:
        return self.proc.poll()

    def fileno(self) -> int:
        """The pipe the child's messages arrive on (for select over several children)."""
        return self.proc.stdout.fileno()

    def send(self, msg: Dict[str, Any]) -> None:
        """One message to the child (a child that died meanwhile: :meth:`read` reports it)."""
        try:
            self.proc.stdin.write((json.dumps(msg) + "\n").encode())
            self.proc.stdin.flush()
        except (BrokenPipeError, OSError):
            pass

    def read(self, timeout: Optional[float] = None):
        """The child's next message; None once its output ended (it died), :data:`TIMEOUT` if none
        came within ``timeout`` s (None: no limit)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while b"\n" not in self._buf:
            wait = None if deadline is None else max(0.0, deadline - time.monotonic())
            ready, _, _ = select.select([self.proc.stdout], [], [], wait)
            if not ready:
                return TIMEOUT
            chunk = os.read(self.fileno(), 1 << 16)
            if not chunk:
                return None
            self._buf += chunk
        line, _, self._buf = self._buf.partition(b"\n")
        return json.loads(line)

    def wait(self, timeout: float = 5.0) -> Optional[int]:
        """The exit status once the child ended within ``timeout`` s; else it is killed."""
        try:
            return self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.kill()
            return self.proc.poll()

    def kill(self) -> None:
        """SIGKILL to the child's session (the child and what it started)."""
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except OSError:
            pass
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            pass

    def stderr_tail(self, limit: int = 4000) -> str:
        """What the child wrote to stderr since the last call (``stderr="capture"``; the last ``limit`` bytes)."""
        if not self._captured:
            return ""
        self._log.seek(self._log_pos)
        data = self._log.read()
        self._log_pos += len(data)
        return data[-limit:].decode("utf-8", "replace")

    def close(self) -> None:
        """End the child: it exits when its input closes, else it is killed after 5 s."""
        if self.proc.poll() is None:
            try:
                self.proc.stdin.close()
            except OSError:
                pass
            self.wait(5.0)
        for f in (self.proc.stdin, self.proc.stdout):
            try:
                f.close()
            except OSError:
                pass
        if self._log is not None and not self._captured:
            self._log.close()
        if self.proc.poll() is not None:
            self._cleanup()


# -- the child's side ---------------------------------------------------------------------
def end_with_parent(parent: int, interval: float = PARENT_WATCH) -> None:
    """End this child (``os._exit``) once ``parent`` has died, even while an FMU call hangs.

    A killed campaign or CLI must not leave a child behind that goes on writing
    into a job's folder (a resumed campaign would then have two writers on one
    CSV). A daemon thread watches ``os.getppid()``: it changes only when the
    parent process dies (unlike Linux's parent-death signal, which follows the
    parent *thread*, and Dask starts workers from threads). ctypes releases the
    GIL during an FMU's C call, so the thread runs while the call hangs.
    """
    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(interval)
        os._exit(1)

    threading.Thread(target=watch, name="end-with-parent", daemon=True).start()


class Channel:
    """The child's end of :class:`Child`: messages in from stdin, out on a private copy of stdout."""

    def __init__(self):
        end_with_parent(int(os.environ.get(PARENT_ENV, os.getppid())))
        self._out = os.fdopen(os.dup(1), "w", encoding="utf-8")
        os.dup2(2, 1)  # what FMUs print goes to stderr, never into the messages
        self.beat: Optional[heartbeat.Heartbeat] = None
        fd = os.environ.get(HEARTBEAT_ENV)
        if fd:
            self._mm = mmap.mmap(int(fd), heartbeat.SIZE)
            self.beat = heartbeat.Heartbeat.from_buffer(self._mm)
            heartbeat.install(self.beat)

    def send(self, msg: Dict[str, Any]) -> None:
        self._out.write(json.dumps(msg, default=str) + "\n")
        self._out.flush()

    def __iter__(self) -> Iterator[Dict[str, Any]]:
        """The parent's messages, until it closes the child's input."""
        for line in sys.stdin:
            if line.strip():
                yield json.loads(line)

    def close(self) -> None:
        self._out.close()
