"""One co-simulation FMU instance (FMI 2.0 or 3.0) driven through fmpy, by variable name.

This module knows FMI only: it treats our FMUs exactly like a third-party one.
It is the one FMU access layer: FMI 2.0 through ``fmpy.fmi2.FMU2Slave``, FMI
3.0 through ``fmpy.fmi3.FMU3Slave`` (Float64/Int32/Boolean/... functions,
``fmi3DoStep`` with its event flags), a platform check before anything is
loaded, and source FMUs compiled once into a cache (:func:`cosim.fmi.binaries.binary_info`; the model
description, FMI version and SHA-256 of a file: :mod:`cosim.fmi.description`; both are importable from here).
Errors become :class:`FMUError` with a one-line message that names the FMU,
the FMI call and the FMU's own log lines. Every FMI call publishes which FMU
(by role: the instance name) and which call it is in through
:mod:`cosim.fmi.heartbeat`, so a supervisor can name the call a crash or hang
happened in (:mod:`cosim.runtime.isolation`).
"""
from __future__ import annotations

import atexit
import ctypes
import itertools
import os
import shutil
import sys
import tempfile
from ctypes import byref
from pathlib import Path
from typing import Callable, Dict, Iterable, List, Mapping, Optional, Sequence, Tuple

import fmpy
from fmpy import extract
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
from fmpy.fmi2 import fmi2Boolean, fmi2Integer, fmi2Real, fmi2String
from fmpy.fmi2 import fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE
from fmpy.fmi1 import calloc, free
from fmpy.fmi3 import FMU3Slave

from cosim.fmi import heartbeat
from cosim.fmi.binaries import binary_info, binary_platforms, cache_dir, this_platform  # noqa: F401
from cosim.fmi.description import (FMI_VERSIONS, FMUError, fmi_major, parse_description,  # noqa: F401
                                   read_description, sha256)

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


# -- types: one family name per FMI 2.0/3.0 type ------------------------------------
#: FMI 2.0 / 3.0 variable type -> contract type family
FAMILY = {"Real": "Real", "Float64": "Real", "Float32": "Real",
          "Integer": "Integer", "Enumeration": "Integer", **{t: "Integer" for t in (
              "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32", "Int64", "UInt64")},
          "Boolean": "Boolean", "String": "String"}


def type_family(kind: str) -> str:
    """'Real', 'Integer', 'Boolean' or 'String' for an FMI 2.0/3.0 type name (Binary, Clock: unchanged)."""
    return FAMILY.get(kind, kind)


#: FMI type -> (get/set function suffix, ctypes type) per FMI major version
_API = {
    "2": {"Real": ("Real", fmi2Real), "Integer": ("Integer", fmi2Integer), "Enumeration": ("Integer", fmi2Integer),
          "Boolean": ("Boolean", fmi2Boolean), "String": ("String", fmi2String)},
    "3": {"Float64": ("Float64", ctypes.c_double), "Float32": ("Float32", ctypes.c_float),
          "Int8": ("Int8", ctypes.c_int8), "UInt8": ("UInt8", ctypes.c_uint8), "Int16": ("Int16", ctypes.c_int16),
          "UInt16": ("UInt16", ctypes.c_uint16), "Int32": ("Int32", ctypes.c_int32),
          "UInt32": ("UInt32", ctypes.c_uint32), "Int64": ("Int64", ctypes.c_int64),
          "UInt64": ("UInt64", ctypes.c_uint64), "Enumeration": ("Int64", ctypes.c_int64),
          "Boolean": ("Boolean", ctypes.c_bool), "String": ("String", ctypes.c_char_p)},
}


class FMUInstance:
    """An instantiated co-simulation FMU (FMI 2.0 or 3.0), addressed by variable names.

    ``log`` collects the FMU's messages as ``(status label, text)``;
    ``binary`` says how it runs here (:func:`binary_info`); ``fmi`` is '2' or
    '3'. FMI 3.0: instantiated without event mode and early return, so
    ``fmi3DoStep``'s event flags need no handling; its ``terminateSimulation``
    flag ends the run like an error status. Function names in messages are
    the FMU's (``fmi2DoStep``/``fmi3DoStep``). Picklable arguments only: a
    child process builds its own instance from the path.
    """

    def __init__(self, path, instance_name: Optional[str] = None, logging_on: bool = True):
        self.path = Path(path)
        self.description = read_description(self.path)
        self.fmi = fmi_major(self.description)
        self.name = instance_name or self.description.modelName
        self.variables = {v.name: v for v in self.description.modelVariables}
        self.log: List[Tuple[str, str]] = []
        self.fatal = False  # after a fatal status the standard allows no further call
        self._slave = None
        self._api = _API[self.fmi]
        self._pre = f"fmi{self.fmi}"
        self._beat = heartbeat.current
        self._words = heartbeat.words(self._beat)
        self.binary = binary_info(self.path, self.description)
        global loaded_any
        loaded_any = True
        try:
            self._dir = self.binary["cache"] if self.binary["compiled_from_sources"] else extracted(self.path)
            kwargs = dict(guid=self.description.guid, unzipDirectory=self._dir,
                          modelIdentifier=self.description.coSimulation.modelIdentifier, instanceName=self.name)
            instantiate = "fmi2Instantiate" if self.fmi == "2" else "fmi3InstantiateCoSimulation"
            self._enter(instantiate)  # loading the library is part of it
            try:
                self._slave = (FMU2Slave if self.fmi == "2" else FMU3Slave)(**kwargs)
            finally:
                self._beat.seq += 1
            self._slave.component = None
            if self.fmi == "2":
                self._callbacks, self._log_id = _callbacks(self._on_log)
                self._call("fmi2Instantiate", self._slave.instantiate, callbacks=self._callbacks,
                           loggingOn=logging_on)
            else:
                self._call("fmi3InstantiateCoSimulation", self._slave.instantiate, loggingOn=logging_on,
                           logMessage=self._on_log3)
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
            self._call(f"{self._pre}Set{kind}", getattr(self._slave, f"set{kind}"), refs, vals)

    def get(self, names: Iterable[str]) -> Dict[str, object]:
        """Values of the named variables, in the order given."""
        names = list(names)
        values: Dict[str, object] = {}
        for kind, group in self._by_type(names).items():
            refs = [self.variables[n].valueReference for n in group]
            got = self._call(f"{self._pre}Get{kind}", getattr(self._slave, f"get{kind}"), refs)
            values.update(zip(group, (_READ[type_family(kind)](v) for v in got)))
        return {n: values[n] for n in names}

    # -- fast path: value references resolved once ------------------------------
    def _invoker(self, fname: str, fn, args: tuple) -> Callable[[], None]:
        """A function making FMI call ``fname`` as ``fn(*args)``, with the heartbeat's stores around it and the
        status check after it: the one body of every call of :meth:`reader`, :meth:`writer` and :meth:`stepper`."""
        words, where, check = self._words, heartbeat.code(self.name, fname), self._check
        seq, at = heartbeat.SEQ, heartbeat.WHERE

        def call() -> None:
            words[at] = where
            words[seq] += 1
            status = fn(*args)
            words[seq] += 1
            if status > 1:
                check(fname, status)

        return call

    def _plan(self, names: List[str], op: str):
        """Per FMI type, in the order of their first name: (call, value buffer, positions in ``names``, type
        family, names). ``call`` (:meth:`_invoker`) is the FMU's own function at the same address, called without
        ctypes' per-argument conversion: its arguments are ctypes objects made once (instance pointer, value
        references, their count, the buffer; FMI 3.0 also the buffer's length)."""
        plan = []
        component = ctypes.c_void_p(self._slave.component)
        for kind, group in self._by_type(names).items():
            fname = f"{self._pre}{op}{kind}"
            vrs = (ctypes.c_uint * len(group))(*[self.variables[n].valueReference for n in group])
            buf = (self._ctype(kind) * len(group))()
            count = ctypes.c_size_t(len(group))
            args = (component, vrs, count, buf, count) if self.fmi == "3" else (component, vrs, count, buf)
            plan.append((self._invoker(fname, self._unconverted(fname), args), buf, [names.index(n) for n in group],
                         type_family(kind), group))
        return sorted(plan, key=lambda part: part[2][0])

    def reader(self, names: Sequence[str]) -> Callable[[], List[object]]:
        """A function returning the current values of ``names`` (in that order) as a new list.

        Value references and ctypes buffers are prepared once, so a call costs
        one FMI get per variable type and no name lookups (for per-cycle use).
        Where each type's names are consecutive in ``names`` (as in
        ``["CA50", "IMEP", "misfire"]``), the list is the buffers one after another.
        """
        names = list(names)
        plan = [(call, buf, _READ_CONVERT.get(family), positions) for call, buf, positions, family, _ in
                self._plan(names, "Get")]
        in_runs = [i for part in plan for i in part[3]] == list(range(len(names)))  # each type's names in one run
        if in_runs and len(plan) == 1:  # the common cases: one get, or two (below), and no loop around them
            (call, buf, conv, _), = plan

            def read_one() -> List[object]:
                call()
                return buf[:] if conv is None else [*map(conv, buf[:])]

            return read_one
        if in_runs and len(plan) == 2:
            (call_a, buf_a, conv_a, _), (call_b, buf_b, conv_b, _) = plan

            def read_two() -> List[object]:
                call_a()
                call_b()
                out = buf_a[:] if conv_a is None else [*map(conv_a, buf_a[:])]
                out += buf_b[:] if conv_b is None else map(conv_b, buf_b[:])
                return out

            return read_two
        n_total = len(names)

        def read() -> List[object]:
            out: List[object] = [None] * n_total
            for call, buf, conv, positions in plan:
                call()
                for i, v in zip(positions, buf[:] if conv is None else map(conv, buf[:])):
                    out[i] = v
            return out

        return read

    def writer(self, names: Sequence[str]) -> Callable[[Sequence[object]], None]:
        """A function setting ``names`` from a sequence of values, the first ``len(names)`` of it in the order
        of ``names``: one FMI set per variable type (see :meth:`reader`)."""
        names = list(names)
        plan = [(call, buf, _span(pos), pos, family, group) for call, buf, pos, family, group in self._plan(names, "Set")]
        fmu = self.name

        def fill(values: Sequence[object], buf, span, positions, family: str, group) -> None:
            """``buf`` from ``values`` (their ``positions``; Real ones at ``span`` in one slice where it is one)."""
            if family == "Real":
                try:
                    buf[:] = values[span[0]:span[1]] if span is not None else [values[i] for i in positions]
                    return
                except TypeError:
                    pass
            for j, i in enumerate(positions):
                buf[j] = _to_c(family, convert_value(family, values[i], group[j], fmu))

        if len(plan) == 1 and plan[0][4] == "Real" and plan[0][2] is not None:  # one slice, one set
            call, buf, (start, stop), *_ = plan[0]

            def write_reals(values: Sequence[object]) -> None:
                try:
                    buf[:] = values[start:stop]
                except TypeError:
                    fill(values, *plan[0][1:])
                call()

            return write_reals

        def write(values: Sequence[object]) -> None:
            for call, *part in plan:
                fill(values, *part)
                call()

        return write

    def stepper(self) -> Callable[[float, float], None]:
        """A function ``step(t, h)`` doing one doStep without per-call overhead (FMI 3.0: its
        ``terminateSimulation`` flag ends the run like an error status)."""
        t_c, h_c = ctypes.c_double(), ctypes.c_double()
        fname = f"{self._pre}DoStep"
        component = ctypes.c_void_p(self._slave.component)
        if self.fmi == "2":
            call = self._invoker(fname, self._unconverted(fname), (component, t_c, h_c, ctypes.c_int(1)))

            def step(t: float, h: float) -> None:
                t_c.value = t
                h_c.value = h
                call()

            return step
        flags = [ctypes.c_bool(), ctypes.c_bool(), ctypes.c_bool()]
        last = ctypes.c_double()
        call = self._invoker(fname, self._unconverted(fname),
                             (component, t_c, h_c, ctypes.c_bool(True), *(byref(f) for f in flags), byref(last)))
        terminate, check = flags[1], self._check

        def step3(t: float, h: float) -> None:
            t_c.value = t
            h_c.value = h
            call()
            if terminate.value:
                check("fmi3DoStep (terminateSimulation = true)", 2)

        return step3

    def _raw(self, fname: str):
        """The shared library's FMI function (ctypes), bypassing fmpy's wrapper."""
        return self._slave._functions[fname]

    def _unconverted(self, fname: str):
        """The FMI function ``fname`` at the same address with no argument types declared: ctypes passes
        ctypes objects as they are instead of checking and converting each argument (status as int)."""
        return ctypes.CFUNCTYPE(ctypes.c_int)(ctypes.cast(self._raw(fname), ctypes.c_void_p).value)

    def _ctype(self, kind: str):
        return self._api[kind][1]

    # -- raw access, for tools that probe an FMU with any call in any state (cosim.tools.fuzz)
    @property
    def slave(self):
        """The fmpy ``FMU2Slave``/``FMU3Slave`` of this instance (None once freed), for the FMI calls this
        class does not wrap (FMU state get/set/serialize, a mode change in any state); its calls raise
        fmpy's ``FMICallException`` on an error status and bypass the heartbeat."""
        return self._slave

    @property
    def component(self):
        """The fmi2Component / fmi3Instance of this instance (None once freed)."""
        return self._slave.component if self._slave is not None else None

    def function(self, fname: str):
        """The FMU's C function ``fname`` (ctypes): returns the raw status, never raises."""
        return self._raw(fname)

    def free_instance(self) -> None:
        """FreeInstance as it is (no Terminate first, unlike :meth:`close`), then unload."""
        if self._slave is not None and self._slave.component:
            self._slave.freeInstance()
        self._slave = None
        _LOG_SINKS.pop(getattr(self, "_log_id", None), None)

    def _check(self, call: str, status: int) -> None:
        """Raise FMUError for an FMI status worse than warning (as :meth:`_call` does)."""
        self.fatal = self.fatal or status == 4
        label = STATUS_LABELS[status] if 0 <= status < len(STATUS_LABELS) else str(status)
        err = FMUError(f"{self.name}: {call} returned {label}{_log_tail(self.log[-5:])}")
        err.status = status
        raise err

    def _by_type(self, names: Iterable[str]) -> Dict[str, List[str]]:
        """Names grouped by the get/set function suffix of their type (Real, Float64, Int32, ...)."""
        groups: Dict[str, List[str]] = {}
        for name in names:
            v = self.variable(name)
            if v.type not in self._api:
                raise FMUError(f"{self.name}: variable {name!r} has type {v.type}, which the master does not "
                               "exchange")
            groups.setdefault(self._api[v.type][0], []).append(name)
        return groups

    # -- life cycle ---------------------------------------------------------------
    def initialize(self, start_time: float = 0.0, parameters: Optional[Mapping[str, object]] = None) -> None:
        if self.fmi == "2":
            self._call("fmi2SetupExperiment", self._slave.setupExperiment, startTime=start_time)
            self._call("fmi2EnterInitializationMode", self._slave.enterInitializationMode)
        else:
            self._call("fmi3EnterInitializationMode", self._slave.enterInitializationMode, startTime=start_time)
        if parameters:
            self.set(parameters)
        self._call(f"{self._pre}ExitInitializationMode", self._slave.exitInitializationMode)

    def do_step(self, t: float, h: float) -> None:
        result = self._call(f"{self._pre}DoStep", self._slave.doStep, t, h)
        if self.fmi == "3" and result[1]:
            self._check("fmi3DoStep (terminateSimulation = true)", 2)

    def close(self) -> None:
        """Terminate and free the instance (not after a fatal status)."""
        if self._slave is not None and not self.fatal:
            # a failed instantiation leaves no component: only the library to unload
            pre = self._pre
            calls = (((f"{pre}Terminate", self._slave.terminate), (f"{pre}FreeInstance", self._slave.freeInstance))
                     if self._slave.component else ((f"{pre}FreeInstance", self._slave.freeLibrary),))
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

    def _on_log3(self, env, status, category, message) -> None:
        """fmi3LogMessageCallback (called from C: must not raise)."""
        try:
            text = message.decode("utf-8", "replace") if isinstance(message, bytes) else str(message or "")
            self._on_log(int(status), text)
        except Exception:
            pass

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


_READ = {"Real": float, "Integer": int, "Boolean": bool,
         "String": lambda v: v.decode("utf-8", "replace") if isinstance(v, bytes) else (v or "")}
#: type family -> conversion of a buffer's values (None: a slice of the buffer already holds float or int)
_READ_CONVERT = {"Boolean": bool, "String": _READ["String"]}


def _span(positions: Sequence[int]) -> Optional[Tuple[int, int]]:
    """(start, stop) if ``positions`` are consecutive, increasing indices, else None."""
    start = positions[0]
    return (start, start + len(positions)) if list(positions) == list(range(start, start + len(positions))) else None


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


#: value range of the FMI integer types (an out-of-range value would wrap silently in ctypes)
_INT_RANGE = {"Integer": 32, "Int32": 32, "Int8": 8, "Int16": 16, "Int64": 64, "UInt8": -8, "UInt16": -16,
              "UInt32": -32, "UInt64": -64}


def convert_value(kind: str, value, name: str, fmu: str):
    """``value`` as the Python type of an FMI ``kind`` variable (FMI 2.0 or 3.0 type), or FMUError (one line)."""
    bits = _INT_RANGE.get(kind)
    kind = type_family(kind)
    given = value
    try:
        if kind == "Real":
            try:
                return float(value)
            except (TypeError, ValueError):
                raise ValueError("not a number") from None
        if kind == "Integer":
            if isinstance(value, str):  # "5" and "5.0" as a user types them; "2.5", "abc" not
                try:
                    value = int(value.strip())
                except ValueError:
                    try:
                        value = float(value.strip())
                    except ValueError:
                        raise ValueError("not an integer") from None
            if isinstance(value, float) and not value.is_integer():
                raise ValueError("not a whole number")
            value = int(value)
            if bits is not None:
                lo, hi = (-2 ** (bits - 1), 2 ** (bits - 1) - 1) if bits > 0 else (0, 2 ** -bits - 1)
                if not lo <= value <= hi:
                    raise ValueError(f"outside the range of its type, {lo} .. {hi}")
            return value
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
        raise FMUError(f"{fmu}: value {given!r} for {kind} variable {name!r}: {exc}") from None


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
