"""One co-simulation FMU instance driven through fmpy, by variable name.

This module knows FMI only: it treats our FMUs exactly like a third-party one.
Errors become :class:`FMUError` with a one-line message that names the FMU,
the FMI call and the FMU's own log lines. Every FMI call publishes which FMU
(by role: the instance name) and which call it is in through
:mod:`cosim.heartbeat`, so a supervisor can name the call a crash or hang
happened in (:mod:`cosim.isolation`).
"""
from __future__ import annotations

import atexit
import hashlib
import itertools
import os
import shutil
import sys
import tempfile
import zipfile
from ctypes import byref
from pathlib import Path
from typing import Callable, Dict, Iterable, List, Mapping, Optional, Sequence, Tuple

from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
from fmpy.fmi2 import fmi2Boolean, fmi2Integer, fmi2Real, fmi2String, fmi2ValueReference
from fmpy.fmi2 import fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE
from fmpy.fmi1 import calloc, free

from cosim import heartbeat

STATUS_LABELS = ["OK", "WARNING", "DISCARD", "ERROR", "FATAL", "PENDING"]


_EXTRACTED: Dict[Tuple[str, int, int], str] = {}


def extracted(path: Path) -> str:
    """The folder ``path`` is extracted to, once per file version and process.

    Instances of one FMU share it, and it lives until the process exits: a
    Python FMU's modules stay cached in ``sys.modules`` with their file paths in
    this folder, so removing it when one instance closes would break the next.
    """
    stat = path.stat()
    key = (str(path.resolve()), stat.st_mtime_ns, stat.st_size)
    if key not in _EXTRACTED:
        folder = tempfile.mkdtemp(prefix=f"rcci_{path.stem}_")
        extract(str(path), folder)
        _EXTRACTED[key] = folder
    return _EXTRACTED[key]


_REMOVE_AT_EXIT: List[str] = []


def remove_at_exit(folder) -> None:
    """Remove ``folder`` when the process leaves (see :func:`extracted` for why not earlier)."""
    _REMOVE_AT_EXIT.append(str(folder))


def remove_extracted() -> None:
    """Remove every folder this process extracted FMUs into (at exit)."""
    for folder in [*_EXTRACTED.values(), *_REMOVE_AT_EXIT]:
        shutil.rmtree(folder, ignore_errors=True)
    _EXTRACTED.clear()
    _REMOVE_AT_EXIT.clear()


atexit.register(remove_extracted)


def exit_process(code: int = 0) -> None:
    """End a host process that loaded FMUs: flush, clean up, ``os._exit(code)``.

    pythonfmu 0.7 FMUs read freed memory in their exit-time finalizer
    (``finalizePythonInterpreter`` runs from ``_dl_fini`` after the exit
    handlers freed its ``PyState``; seen with valgrind), which sometimes
    aborts the process after all work is done. ``os._exit`` skips the native
    finalizers; nothing of ours is lost since files are flushed first.
    """
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except Exception:  # a closed stream has nothing to flush
            pass
    if _EXTRACTED or _REMOVE_AT_EXIT or loaded_any:
        remove_extracted()
        os._exit(code)
    sys.exit(code)


#: True once this process has loaded an FMU's binary
loaded_any = False


class FMUError(Exception):
    """A failed FMU: unusable file, unknown variable, or a failing FMI call."""


def sha256(path) -> str:
    """SHA-256 of a file (an FMU, a scenario), hex."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def parse_description(path):
    """Model description of any FMU file, or FMUError (one line)."""
    path = Path(path)
    if not path.is_file():
        raise FMUError(f"{path}: no such file")
    if not zipfile.is_zipfile(path):
        raise FMUError(f"{path}: not an FMU (not a zip archive)")
    try:
        return read_model_description(str(path), validate=False)
    except Exception as exc:  # fmpy raises several types for broken archives
        raise FMUError(f"{path}: not a readable FMU: {exc}") from None


def read_description(path):
    """Model description of a co-simulation FMI 2.0 FMU, or FMUError (one line)."""
    path = Path(path)
    md = parse_description(path)
    if md.fmiVersion != "2.0":
        raise FMUError(f"{path}: FMI version {md.fmiVersion} is not supported (FMI 2.0 co-simulation only)")
    if md.coSimulation is None:
        raise FMUError(f"{path}: model-exchange-only FMU; a co-simulation FMU is required")
    return md


class FMUInstance:
    """An instantiated co-simulation FMU, addressed by variable names.

    ``log`` collects the FMU's messages as ``(status label, text)``.
    """

    def __init__(self, path, instance_name: Optional[str] = None, logging_on: bool = True):
        self.path = Path(path)
        self.description = read_description(self.path)
        self.name = instance_name or self.description.modelName
        self.variables = {v.name: v for v in self.description.modelVariables}
        self.log: List[Tuple[str, str]] = []
        self.fatal = False  # after fmi2Fatal the FMI 2.0 standard allows no further call
        self._slave = None
        self._beat = heartbeat.current
        global loaded_any
        loaded_any = True
        try:
            self._dir = extracted(self.path)
            self._callbacks, self._log_id = _callbacks(self._on_log)
            self._enter("fmi2Instantiate")  # loading the library is part of it
            try:
                self._slave = FMU2Slave(
                    guid=self.description.guid,
                    unzipDirectory=self._dir,
                    modelIdentifier=self.description.coSimulation.modelIdentifier,
                    instanceName=self.name,
                )
            finally:
                self._beat.seq += 1
            self._slave.component = None
            self._call("fmi2Instantiate", self._slave.instantiate, callbacks=self._callbacks, loggingOn=logging_on)
        except BaseException:
            self.close()
            raise

    # -- variables --------------------------------------------------------------
    def variable(self, name: str):
        try:
            return self.variables[name]
        except KeyError:
            raise FMUError(
                f"{self.name}: has no variable {name!r}; its variables: {', '.join(sorted(self.variables))}"
            ) from None

    def set(self, values: Mapping[str, object]) -> None:
        """Set variables by name (type taken from the model description)."""
        for kind, names in self._by_type(values).items():
            refs = [self.variables[n].valueReference for n in names]
            vals = [convert_value(kind, values[n], n, self.name) for n in names]
            self._call(f"fmi2Set{kind}", getattr(self._slave, f"set{kind}"), refs, vals)

    def get(self, names: Iterable[str]) -> Dict[str, object]:
        """Values of the named variables, in the order given."""
        names = list(names)
        values: Dict[str, object] = {}
        for kind, group in self._by_type(names).items():
            refs = [self.variables[n].valueReference for n in group]
            values.update(zip(group, self._call(f"fmi2Get{kind}", getattr(self._slave, f"get{kind}"), refs)))
        return {n: values[n] for n in names}

    # -- fast path: value references resolved once ------------------------------
    def reader(self, names: Sequence[str]) -> Callable[[], List[object]]:
        """A function returning the current values of ``names`` (in that order).

        Value references and ctypes buffers are prepared once, so a call costs
        one FMI get per variable type and no name lookups (for per-cycle use).
        """
        names = list(names)
        plan = []  # (raw fmi2Get function, name, vr array, value buffer, positions, converter)
        for kind, group in self._by_type(names).items():
            fname = f"fmi2Get{kind}"
            ctype = _CTYPES[kind]
            vrs = (fmi2ValueReference * len(group))(*[self.variables[n].valueReference for n in group])
            buf = (ctype * len(group))()
            conv = _READ[kind]
            plan.append((self._raw(fname), fname, vrs, buf, [names.index(n) for n in group], conv))
        n_total = len(names)
        component = self._slave.component
        check, beat = self._check, self._beat
        plan = [p + (heartbeat.code(self.name, p[1]),) for p in plan]

        def read() -> List[object]:
            out = [None] * n_total
            for fn, fname, vrs, buf, positions, conv, where in plan:
                beat.where = where
                beat.seq += 1
                status = fn(component, vrs, len(vrs), buf)
                beat.seq += 1
                if status > 1:
                    check(fname, status)
                for i, v in zip(positions, buf):
                    out[i] = conv(v)
            return out

        return read

    def writer(self, names: Sequence[str]) -> Callable[[Sequence[object]], None]:
        """A function setting ``names`` (in that order) from a sequence of values (see :meth:`reader`)."""
        names = list(names)
        plan = []
        for kind, group in self._by_type(names).items():
            fname = f"fmi2Set{kind}"
            vrs = (fmi2ValueReference * len(group))(*[self.variables[n].valueReference for n in group])
            buf = (_CTYPES[kind] * len(group))()
            plan.append((self._raw(fname), fname, vrs, buf, [names.index(n) for n in group], kind, group))
        component = self._slave.component
        check, fmu, beat = self._check, self.name, self._beat
        plan = [p + (heartbeat.code(self.name, p[1]),) for p in plan]

        def write(values: Sequence[object]) -> None:
            for fn, fname, vrs, buf, positions, kind, group, where in plan:
                if kind == "Real":
                    try:
                        for j, i in enumerate(positions):
                            buf[j] = values[i]
                    except TypeError:
                        for j, i in enumerate(positions):
                            buf[j] = convert_value(kind, values[i], group[j], fmu)
                else:
                    for j, i in enumerate(positions):
                        buf[j] = _to_c(kind, convert_value(kind, values[i], group[j], fmu))
                beat.where = where
                beat.seq += 1
                status = fn(component, vrs, len(vrs), buf)
                beat.seq += 1
                if status > 1:
                    check(fname, status)

        return write

    def stepper(self) -> Callable[[float, float], None]:
        """A function ``step(t, h)`` doing fmi2DoStep without per-call overhead."""
        fn = self._raw("fmi2DoStep")
        component = self._slave.component
        check, beat = self._check, self._beat
        where = heartbeat.code(self.name, "fmi2DoStep")

        def step(t: float, h: float) -> None:
            beat.where = where
            beat.seq += 1
            status = fn(component, t, h, 1)
            beat.seq += 1
            if status > 1:
                check("fmi2DoStep", status)

        return step

    def _raw(self, fname: str):
        """The shared library's FMI function (ctypes), bypassing fmpy's wrapper."""
        return self._slave._functions[fname]

    def _check(self, call: str, status: int) -> None:
        """Raise FMUError for an FMI status worse than warning (as :meth:`_call` does)."""
        self.fatal = self.fatal or status == 4
        label = STATUS_LABELS[status] if 0 <= status < len(STATUS_LABELS) else str(status)
        err = FMUError(f"{self.name}: {call} returned {label}{_log_tail(self.log[-5:])}")
        err.status = status
        raise err

    def _by_type(self, names: Iterable[str]) -> Dict[str, List[str]]:
        groups: Dict[str, List[str]] = {}
        for name in names:
            kind = self.variable(name).type
            groups.setdefault("Integer" if kind == "Enumeration" else kind, []).append(name)
        return groups

    # -- life cycle ---------------------------------------------------------------
    def initialize(self, start_time: float = 0.0, parameters: Optional[Mapping[str, object]] = None) -> None:
        self._call("fmi2SetupExperiment", self._slave.setupExperiment, startTime=start_time)
        self._call("fmi2EnterInitializationMode", self._slave.enterInitializationMode)
        if parameters:
            self.set(parameters)
        self._call("fmi2ExitInitializationMode", self._slave.exitInitializationMode)

    def do_step(self, t: float, h: float) -> None:
        self._call("fmi2DoStep", self._slave.doStep, t, h)

    def close(self) -> None:
        """Terminate and free the instance (not after fmi2Fatal)."""
        if self._slave is not None and not self.fatal:
            # a failed fmi2Instantiate leaves no component: only the library to unload
            calls = ((("fmi2Terminate", self._slave.terminate), ("fmi2FreeInstance", self._slave.freeInstance))
                     if self._slave.component else (("fmi2FreeInstance", self._slave.freeLibrary),))
            for call, fn in calls:
                self._enter(call)
                try:
                    fn()
                except Exception:
                    pass
                finally:
                    self._beat.seq += 1
        self._slave = None
        _LOG_SINKS.pop(getattr(self, "_log_id", None), None)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- internals ----------------------------------------------------------------
    def _on_log(self, status: int, text: str) -> None:
        label = STATUS_LABELS[status] if 0 <= status < len(STATUS_LABELS) else str(status)
        self.log.append((label, text))

    def _enter(self, call: str) -> None:
        """Publish (heartbeat) that this FMU is entering FMI call ``call``; the caller adds 1 to ``seq`` after it."""
        self._beat.where = heartbeat.code(self.name, call)
        self._beat.seq += 1

    def _call(self, call: str, fn, *args, **kwargs):
        mark = len(self.log)
        self._enter(call)
        try:
            return fn(*args, **kwargs)
        except FMICallException as exc:
            self.fatal = self.fatal or exc.status == 4
            status = STATUS_LABELS[exc.status] if 0 <= exc.status < len(STATUS_LABELS) else str(exc.status)
            err = FMUError(f"{self.name}: {call} returned {status}{_log_tail(self.log[mark:])}")
            err.status = exc.status
            raise err from None
        except FMUError:
            raise
        except Exception as exc:
            raise FMUError(f"{self.name}: {call} failed: {exc}{_log_tail(self.log[mark:])}") from None
        finally:
            self._beat.seq += 1


_CTYPES = {"Real": fmi2Real, "Integer": fmi2Integer, "Boolean": fmi2Boolean, "String": fmi2String}
_READ = {"Real": float, "Integer": int, "Boolean": bool,
         "String": lambda v: v.decode("utf-8", "replace") if v else ""}


def _to_c(kind: str, value):
    if kind == "Boolean":
        return 1 if value else 0
    if kind == "String":
        return value.encode("utf-8")
    return value


def _log_tail(lines) -> str:
    if not lines:
        return ""
    return "; FMU log: " + " | ".join(f"[{s}] {t.strip()}" for s, t in lines[-5:])


def convert_value(kind: str, value, name: str, fmu: str):
    """``value`` as the Python type of an FMI ``kind`` variable, or FMUError (one line)."""
    try:
        if kind == "Real":
            return float(value)
        if kind == "Integer":
            if isinstance(value, float) and not value.is_integer():
                raise ValueError("not a whole number")
            return int(value)
        if kind == "Boolean":
            if isinstance(value, str):
                if value.lower() in ("true", "1"):
                    return True
                if value.lower() in ("false", "0"):
                    return False
                raise ValueError("not a Boolean")
            return bool(value)
        return str(value)
    except (TypeError, ValueError) as exc:
        raise FMUError(f"{fmu}: value {value!r} for {kind} variable {name!r}: {exc}") from None


#: instance id -> log sink. fmpy's native logger proxy (which formats the
#: printf-style messages ctypes cannot) keeps ONE logger per process, the one
#: registered last; so every instance registers the same dispatcher and is told
#: apart by the componentEnvironment pointer the FMU passes back.
_LOG_SINKS: Dict[int, object] = {}
_INSTANCE_IDS = itertools.count(1)


def _dispatch(env, instance_name, status, category, message):
    sink = _LOG_SINKS.get(env or 0)
    if sink is not None:
        sink(int(status), message.decode("utf-8", "replace") if message else "")


_LOGGER = fmi2CallbackLoggerTYPE(_dispatch)  # module-level: never freed while FMUs may log


def _callbacks(sink) -> Tuple[fmi2CallbackFunctions, int]:
    """FMI callbacks whose log messages reach ``sink``; returns (callbacks, id)."""
    instance_id = next(_INSTANCE_IDS)
    _LOG_SINKS[instance_id] = sink
    callbacks = fmi2CallbackFunctions()
    callbacks.logger = _LOGGER
    callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    callbacks.componentEnvironment = instance_id
    try:  # formats printf-style messages before they reach _dispatch
        from fmpy.logging import addLoggerProxy

        addLoggerProxy(byref(callbacks))
    except Exception:
        pass
    return callbacks, instance_id
