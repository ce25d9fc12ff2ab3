"""One co-simulation FMU instance driven through fmpy, by variable name.

This module knows FMI only: it treats our FMUs exactly like a third-party one.
Errors become :class:`FMUError` with a one-line message that names the FMU,
the FMI call and the FMU's own log lines.
"""
from __future__ import annotations

import shutil
import tempfile
import zipfile
from ctypes import byref
from pathlib import Path
from typing import Dict, Iterable, List, Mapping, Optional, Tuple

from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
from fmpy.fmi2 import fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE
from fmpy.fmi1 import calloc, free

STATUS_LABELS = ["OK", "WARNING", "DISCARD", "ERROR", "FATAL", "PENDING"]


class FMUError(Exception):
    """A failed FMU: unusable file, unknown variable, or a failing FMI call."""


def read_description(path):
    """Model description of a co-simulation FMI 2.0 FMU, or FMUError (one line)."""
    path = Path(path)
    if not path.is_file():
        raise FMUError(f"{path}: no such file")
    if not zipfile.is_zipfile(path):
        raise FMUError(f"{path}: not an FMU (not a zip archive)")
    try:
        md = read_model_description(str(path), validate=False)
    except Exception as exc:  # fmpy raises several types for broken archives
        raise FMUError(f"{path}: not a readable FMU: {exc}") from None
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
        self._dir = tempfile.mkdtemp(prefix=f"rcci_{self.description.coSimulation.modelIdentifier}_")
        self._slave = None
        try:
            extract(str(self.path), self._dir)
            self._callbacks = _callbacks(self._on_log)
            self._slave = FMU2Slave(
                guid=self.description.guid,
                unzipDirectory=self._dir,
                modelIdentifier=self.description.coSimulation.modelIdentifier,
                instanceName=self.name,
            )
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
            vals = [_convert(kind, values[n], n, self.name) for n in names]
            self._call(f"fmi2Set{kind}", getattr(self._slave, f"set{kind}"), refs, vals)

    def get(self, names: Iterable[str]) -> Dict[str, object]:
        """Values of the named variables, in the order given."""
        names = list(names)
        values: Dict[str, object] = {}
        for kind, group in self._by_type(names).items():
            refs = [self.variables[n].valueReference for n in group]
            values.update(zip(group, self._call(f"fmi2Get{kind}", getattr(self._slave, f"get{kind}"), refs)))
        return {n: values[n] for n in names}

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
        """Terminate and free the instance (not after fmi2Fatal), remove its files."""
        if self._slave is not None and not self.fatal:
            for fn in (self._slave.terminate, self._slave.freeInstance):
                try:
                    fn()
                except Exception:
                    pass
            self._slave = None
        shutil.rmtree(self._dir, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- internals ----------------------------------------------------------------
    def _on_log(self, status: int, text: str) -> None:
        label = STATUS_LABELS[status] if 0 <= status < len(STATUS_LABELS) else str(status)
        self.log.append((label, text))

    def _call(self, call: str, fn, *args, **kwargs):
        mark = len(self.log)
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


def _log_tail(lines) -> str:
    if not lines:
        return ""
    return "; FMU log: " + " | ".join(f"[{s}] {t.strip()}" for s, t in lines[-5:])


def _convert(kind: str, value, name: str, fmu: str):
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


def _callbacks(sink) -> fmi2CallbackFunctions:
    def logger(env, instance_name, status, category, message):
        sink(int(status), message.decode("utf-8", "replace") if message else "")

    callbacks = fmi2CallbackFunctions()
    callbacks.logger = fmi2CallbackLoggerTYPE(logger)
    callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    try:  # formats printf-style messages before they reach `logger`
        from fmpy.logging import addLoggerProxy

        addLoggerProxy(byref(callbacks))
    except Exception:
        pass
    return callbacks
