"""The FMI 2.0 co-simulation state machine (FMI 2.0 section 4.2.4) as a master knows it, and what of an FMU
the generator and the machine need (:class:`Target`)."""
from __future__ import annotations

import math
from pathlib import Path
from typing import Optional


def _fmi2_rules():
    """``fmu_common/fmi2.py`` (the FMI 2.0 rules our FMUs apply too), loaded under a private name.

    Importing the package ``fmu_common`` here would put it into ``sys.modules``,
    and every pythonfmu FMU the worker then loads would run this checkout's
    ``fmu_common`` instead of the one it bundles (modules are shared by name).
    """
    import importlib.util

    package = importlib.util.find_spec("fmu_common")  # locates the package without importing it
    path = Path(next(iter(package.submodule_search_locations))) / "fmi2.py"
    spec = importlib.util.spec_from_file_location("cosim._fmi2_rules", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


_RULES = _fmi2_rules()
ERROR, FATAL, INIT, INSTANTIATED = _RULES.ERROR, _RULES.FATAL, _RULES.INITIALIZATION, _RULES.INSTANTIATED
STEP_COMPLETE, STEP_FAILED, TERMINATED = _RULES.STEP_COMPLETE, _RULES.STEP_FAILED, _RULES.TERMINATED
may_set, same_time = _RULES.may_set, _RULES.same_time

TYPES = ("Real", "Integer", "Boolean", "String")

# -- FMI 2.0 co-simulation state machine (FMI 2.0 section 4.2.4) -----------------
FREED, PENDING = "freed", "stepInProgress"
_ANY = {INSTANTIATED, INIT, STEP_COMPLETE, STEP_FAILED, TERMINATED, ERROR}
#: call -> states in which the standard allows it
ALLOWED = {
    "setup": {INSTANTIATED}, "enter": {INSTANTIATED}, "exit": {INIT},
    "set": {INSTANTIATED, INIT, STEP_COMPLETE},
    "get": {INIT, STEP_COMPLETE, STEP_FAILED, TERMINATED, ERROR},
    "step": {STEP_COMPLETE}, "terminate": {STEP_COMPLETE, STEP_FAILED},
    "reset": _ANY, "free": _ANY | {PENDING},
    "getstate": _ANY, "setstate": _ANY, "freestate": _ANY, "serialize": _ANY, "deserialize": _ANY,
}
STATUS = ["OK", "Warning", "Discard", "Error", "Fatal", "Pending"]


class Target:
    """What the generator and the state machine need to know of an FMU (from its modelDescription)."""

    def __init__(self, description, cycle: Optional[float] = None):
        md = description
        self.model_name = md.modelName
        self.vars = [v for v in md.modelVariables]
        self.by_vr = {}
        for v in self.vars:
            self.by_vr.setdefault((_kind(v.type), v.valueReference), v)
        self.vrs = {t: sorted({v.valueReference for v in self.vars if _kind(v.type) == t}) for t in TYPES}
        cs = md.coSimulation
        self.can_state = bool(cs.canGetAndSetFMUstate)
        self.can_serialize = bool(cs.canGetAndSetFMUstate and cs.canSerializeFMUstate)
        de = md.defaultExperiment
        step = float(de.stepSize) if de is not None and de.stepSize else None
        self.cycle = cycle or step or 1.0
        self.max_vr = max([v.valueReference for v in self.vars], default=0)

    def of(self, causality=None, kind=None, settable_in=None) -> list:
        out = []
        for v in self.vars:
            if causality is not None and v.causality not in causality:
                continue
            if kind is not None and _kind(v.type) != kind:
                continue
            if settable_in is not None and not settable(v, settable_in):
                continue
            out.append(v)
        return out


def _kind(type_name: str) -> str:
    return "Integer" if type_name == "Enumeration" else type_name


def settable(v, state: str) -> bool:
    """May ``v`` (an fmpy model variable) be set in ``state``? (FMI 2.0 section 4.2.4, table)."""
    return may_set(v.causality, v.variability, v.initial, state)



def _is_number(x) -> bool:
    try:
        float(x)
        return True
    except (TypeError, ValueError):
        return False


class Machine:
    """The FMI 2.0 co-simulation state of one instance as a master would know it."""

    def __init__(self, target: Target):
        self.t = target
        self.state = INSTANTIATED
        self.time: Optional[float] = None  # the FMU's current time, None if unknown
        self.clean = True  # every call legal, answered OK/Warning, no error logged

    def legal(self, call: list) -> bool:
        op = call[0]
        if self.state not in ALLOWED.get(op, ()):
            return False
        if op == "setup":
            t0, stop = call[1], call[2]
            return math.isfinite(t0) and (stop is None or (math.isfinite(stop) and stop >= t0))
        if op in ("set", "get"):
            kind, vrs = call[1], call[2]
            vs = [self.t.by_vr.get((kind, vr)) for vr in vrs]
            if any(v is None for v in vs):
                return False
            if op == "set":
                if not all(settable(v, self.state) for v in vs):
                    return False
                if kind == "Boolean" and any(x not in (0, 1) for x in call[3]):
                    return False
                if kind == "Integer" and any(not (-2 ** 31 <= x < 2 ** 31) for x in call[3]):
                    return False
            return True
        if op == "step":
            t, h = call[1], call[2]
            if not (math.isfinite(t) and math.isfinite(h) and h > 0):
                return False
            return self.time is None or same_time(t, self.time)
        if op == "deserialize":
            return call[1] >= 0
        return True

    def after(self, call: list, status: int, legal: bool) -> None:
        op = call[0]
        if status == 4:
            self.state = FATAL
            return
        if status == 3:
            self.state = ERROR
            return
        if not legal:
            return  # the standard does not say where an illegal call leaves the FMU; keep ours
        if op == "free":
            self.state = FREED
        elif op == "reset" and status <= 1:
            self.state, self.time = INSTANTIATED, None
        elif op == "setup" and status <= 1:
            self.time = call[1]
        elif op == "enter" and status <= 1:
            self.state = INIT
        elif op == "exit" and status <= 1:
            self.state = STEP_COMPLETE
        elif op == "terminate" and status <= 1:
            self.state = TERMINATED
        elif op == "step":
            if status <= 1:
                self.state, self.time = STEP_COMPLETE, call[1] + call[2]
            elif status == 2:
                self.state, self.time = STEP_FAILED, None
            elif status == 5:
                self.state = PENDING



def read_fmi2(path):
    """Model description of an FMI 2.0 co-simulation FMU, or FMUError (one line).

    The sequences and the state machine are FMI 2.0's; FMI 3.0 FMUs (which
    ``rcci-cosim run`` accepts) are refused here rather than fuzzed with the
    wrong rules.
    """
    from cosim.fmi.fmu_io import FMUError, fmi_major, read_description

    md = read_description(path)
    if fmi_major(md) != "2":
        raise FMUError(f"{path}: FMI {md.fmiVersion}: rcci-cosim fuzz covers FMI 2.0 co-simulation FMUs only")
    return md
