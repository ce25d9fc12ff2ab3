"""Base class of our pythonfmu co-simulation slaves: cycle clock, logging, XML.

Time contract (shared by the plant and the controller FMUs)
-----------------------------------------------------------
Time is in seconds; one engine cycle lasts ``120 / N_e`` s. Cycle ``k``
(1-based) of an instance started at ``t0`` ends at ``t0 + k * period``
(computed, never accumulated). A ``doStep`` over ``[t, t + h]`` completes every
cycle whose end lies in that interval, so a step of whole cycles runs that many
cycles and a shorter step (e.g. a Simulink fixed step of 1 ms) holds the
outputs of the last completed cycle until the next cycle end is reached.

Status contract (what pythonfmu lets a Python FMU return)
---------------------------------------------------------
* ``fmi2OK``: normal operation, also after a clamped input (logged as warning).
* ``fmi2Discard`` (``do_step`` returns False): the step could not be computed:
  an input is NaN/inf, the step is invalid, the parameters given before
  initialization are invalid, or the model failed; the message names the
  variable and value.
* No Python exception ever leaves our FMUs (nor do pythonfmu's own typed
  getters/setters, which raise on a value reference of the wrong type: a host
  error like that is logged and every later ``fmi2DoStep`` returns
  ``fmi2Discard``, also when it came before or during initialization: FMI 2.0
  makes such a call an error (fmi2SetReal on an Integer parameter sets nothing,
  so the instance must not run as if it had; the value is not converted by
  meaning, which would hide the host's bug). pythonfmu 0.7 releases the slave's
  Python objects once in its exception handler and again in ``freeInstance``,
  which corrupts the host's heap: the host crashes later (seen at interpreter
  exit). So invalid parameters are logged as an error at
  ``fmi2ExitInitializationMode`` (which returns OK) and every later
  ``fmi2DoStep`` returns ``fmi2Discard`` with that message.
  pythonfmu cannot return ``fmi2Error``/``fmi2Warning`` either.
Messages reach the host when it instantiates with ``loggingOn=True``.

State contract (fmi2GetFMUstate / fmi2SetFMUstate / serialization)
-------------------------------------------------------------------
Our FMUs are built with ``canGetAndSetFMUstate`` and ``canSerializeFMUstate``
(cosim/tools/build.py). A state is one plain JSON document (a dict): the values of
all registered variables (parameters, inputs, outputs), the slave's own part
(start time, failure) and the subclass's internal state from
:meth:`CycleSlave.model_state` (plant: residual gas, random generator, cycle
clock, latched inputs; controllers: filter state and covariance, last command,
pending delayed commands, previous plan and solver warm start, cycle clock).
It holds only JSON types, so a state restored directly and one that went
through fmi2SerializeFMUstate/fmi2DeSerializeFMUstate are the same data and
restore the same, bit for bit. A state can be restored into another instance
of the same FMU (the model is rebuilt from the state's parameters if they
differ from the instance's).

pythonfmu turns nothing but a Python exception into an error status for the
state calls (and an exception corrupts the host's heap, see above), so these
calls never raise and always return ``fmi2OK``:

* fmi2GetFMUstate that fails (not seen) logs an error and returns a state
  marked invalid;
* fmi2SetFMUstate with an invalid, foreign or corrupt state logs an error
  naming the reason and poisons the instance: every later ``fmi2DoStep``
  returns ``fmi2Discard`` with that message (the instance may be partly
  restored, so it must not go on silently);
* serialization of a state that is not JSON (not seen) yields a state that
  fails as above when restored; deserialization of bytes that are not one of
  our states does the same.
"""
from __future__ import annotations

import json
import math
from math import isfinite
from operator import getitem, setitem
from abc import abstractmethod
from typing import Any, ClassVar, Dict, Optional
from xml.etree.ElementTree import Element, SubElement

from pythonfmu import Boolean, Fmi2Slave, Integer, Real, String
from pythonfmu.enums import Fmi2Causality, Fmi2Initial, Fmi2Status, Fmi2Variability

from fmu_common.fmi2 import INITIALIZATION, INSTANTIATED, STEP_COMPLETE, TERMINATED, may_set, same_time
from fmu_common.variables import UNIT_DEFINITIONS

#: keyword arguments of pythonfmu variables by role: our FMUs' outputs change
#: only at cycle ends (discrete) and are recomputed at initialization (approx);
#: parameters are fixed after initialization
INPUT = dict(causality=Fmi2Causality.input)
OUTPUT = dict(causality=Fmi2Causality.output, variability=Fmi2Variability.discrete, initial=Fmi2Initial.approx)
PARAMETER = dict(causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed)

#: Python type a typed FMI get returns, per pythonfmu variable type (as pythonfmu's own getters)
_CONVERT = {Real: float, Integer: int, Boolean: bool, String: str}

#: Tolerance, in cycles, when deciding whether a cycle end lies inside a step.
CYCLE_TOLERANCE = 1e-6

#: ``format`` of our FMU states (see "State contract" in the module doc)
STATE_FORMAT = "rcci-cosim-fmu-state/1"


def is_finite_number(value) -> bool:
    """True for a finite real number (rejects NaN, +-inf, None, strings)."""
    try:
        return math.isfinite(float(value))
    except (TypeError, ValueError):
        return False


class CycleClock:
    """Maps communication time [s] to completed engine cycles (see module doc)."""

    def __init__(self, t0: float = 0.0, period: float = 0.12):
        if not (is_finite_number(period) and period > 0.0):
            raise ValueError(f"cycle period = {period!r} s: must be a finite number > 0")
        self.t0 = float(t0)
        self.period = float(period)

    def cycles_due(self, t_end: float) -> int:
        """Number of cycles completed at time ``t_end`` [s]."""
        return max(0, math.floor((t_end - self.t0) / self.period + CYCLE_TOLERANCE))

    def end_time(self, k: int) -> float:
        """End time [s] of cycle ``k`` (1-based)."""
        return self.t0 + k * self.period

    def get_state(self) -> list:
        return [self.t0, self.period]

    @classmethod
    def from_state(cls, state) -> "CycleClock":
        t0, period = state
        if not is_finite_number(t0):
            raise ValueError(f"cycle clock t0 = {t0!r} s: must be a finite number")
        return cls(float(t0), float(period))


class CycleSlave(Fmi2Slave):
    """pythonfmu slave with units and a complete, validating modelDescription.

    Subclasses register variables with :meth:`add` (which records units) and
    implement ``do_step``. Outputs are declared ``initial="approx"``: their
    start values are the steady operating point at the default parameters; the
    FMU recomputes them during initialization and lists them as
    InitialUnknowns depending on :attr:`initial_dependencies` (input names).
    Outputs declared ``initial="exact"`` (e.g. a cycle counter) are not.
    During stepping no output depends directly on an input (no feedthrough):
    outputs change only when a cycle completes inside ``doStep``.
    """

    #: input names the outputs depend on during initialization
    initial_dependencies: ClassVar[tuple] = ()
    #: Real outputs that are NaN by design and documented so (a controller on a black-box model has
    #: no T_soc/P_soc estimate); every other non-finite Real output fails the step
    nan_outputs: frozenset = frozenset()

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._units: Dict[str, str] = {}
        self.start_time = 0.0
        self._failure: Optional[str] = None  # why this instance can no longer step
        self._fmi_state = INSTANTIATED  # FMI 2.0 section 4.2.4; pythonfmu's fmi2Reset makes a new slave
        self._time: Optional[float] = None  # where the next fmi2DoStep must start [s]
        self._checked_outputs: Optional[list] = None  # (name, getter) of the outputs that must be finite
        self._settable: Dict[str, frozenset] = {}  # FMI state -> value references a host may set in it
        self._typed: Dict[type, tuple] = {}  # pythonfmu variable type -> _accessors
        self._slots: Dict[int, tuple] = {}  # value reference -> (container, key) holding the value
        self._transfers: Dict[tuple, Optional[tuple]] = {}  # (call, FMI state, references) -> (containers, keys)

    # -- variables -----------------------------------------------------------
    def add(self, variable, unit: Optional[str] = None, slot: Optional[tuple] = None) -> None:
        """Register ``variable``; ``unit`` must be a key of UNIT_DEFINITIONS.  Its value is ``slot`` =
        (list, index), an element of a list the slave keeps, or else the slave's attribute of the variable's
        name (pythonfmu's accessors) unless the variable brings its own getter and setter.  A typed get or set
        of slot and attribute variables moves their values in one pass (:meth:`_transfer`); one of a variable
        with its own accessors, a dotted (nested) name or a class descriptor of its name calls them."""
        if unit is not None:
            if unit not in UNIT_DEFINITIONS:
                raise KeyError(f"unit {unit!r} of {variable.name} has no definition")
            self._units[variable.name] = unit
        plain = variable.getter is None and variable.setter is None and "." not in variable.name and \
            not hasattr(getattr(type(self), variable.name, None), "__set__")
        if slot is not None:
            values, j = slot
            variable.getter, variable.setter = (lambda: values[j]), (lambda v: values.__setitem__(j, v))
        self.register_variable(variable)
        if slot is not None or plain:
            self._slots[variable.value_reference] = slot or (self.__dict__, variable.name)

    # -- what subclasses implement ------------------------------------------------
    @abstractmethod
    def initialize_model(self) -> None:
        """Build the model from the parameters; raise ValueError naming a bad one."""

    @abstractmethod
    def advance(self, current_time: float, t_end: float) -> bool:
        """Advance to ``t_end`` [s]; return False after logging why not."""

    def model_state(self) -> Dict[str, Any]:
        """Internal state that the registered variables do not hold, as JSON types only
        (dict/list/str/float/int/bool/None). Subclasses with internal state override this
        and :meth:`restore_model_state`; the default has none."""
        return {}

    def restore_model_state(self, state: Dict[str, Any]) -> None:
        """Restore :meth:`model_state`'s result (the registered variables, parameters
        included, are already restored). Raise (ValueError) if ``state`` is unusable."""
        if state:
            raise ValueError(f"{type(self).__name__} keeps no internal state, got keys {sorted(state)}")

    # -- FMI calls (exception-safe, see the module doc) ----------------------------
    def _illegal(self, call: str) -> None:
        """Log a call the FMI 2.0 state machine does not allow now (it is ignored)."""
        self.log_error(f"{self.modelName}: {call} is not allowed in state {self._fmi_state} "
                       "(FMI 2.0 section 4.2.4); ignored")

    def setup_experiment(self, start_time: float, stop_time=None, tolerance=None):
        if self._fmi_state != INSTANTIATED:
            return self._illegal("fmi2SetupExperiment")
        if not is_finite_number(start_time or 0.0):
            self.log_error(f"{self.modelName}: fmi2SetupExperiment: start time {start_time!r} s is not finite; "
                           "0 s is used")
            start_time = 0.0
        self.start_time = float(start_time or 0.0)

    def enter_initialization_mode(self):
        if self._fmi_state != INSTANTIATED:
            return self._illegal("fmi2EnterInitializationMode")
        self._fmi_state = INITIALIZATION

    def exit_initialization_mode(self):
        if self._fmi_state != INITIALIZATION:
            return self._illegal("fmi2ExitInitializationMode")
        self._fmi_state, self._time = STEP_COMPLETE, self.start_time
        try:
            self.initialize_model()
        except Exception as exc:  # noqa: BLE001 - nothing may reach pythonfmu's C++
            kind = "invalid parameter" if isinstance(exc, ValueError) else f"initialization failed ({type(exc).__name__})"
            failure = f"{self.modelName}: {kind}: {exc}"
            self.log_error(f"{failure}; every fmi2DoStep will return fmi2Discard")
            self._failure = self._failure or failure  # a host error before it stays the reason

    def terminate(self):
        if self._fmi_state != STEP_COMPLETE:
            return self._illegal("fmi2Terminate")
        self._fmi_state = TERMINATED

    def do_step(self, current_time: float, step_size: float) -> bool:
        if self._fmi_state != STEP_COMPLETE:
            return self.discard(f"{self.modelName}: fmi2DoStep is not allowed in state {self._fmi_state} "
                                "(FMI 2.0 section 4.2.4: only between fmi2ExitInitializationMode and fmi2Terminate)")
        if self._failure is not None:
            return self.discard(self._failure)
        if not (is_finite_number(step_size) and step_size >= 0.0 and is_finite_number(current_time)):
            return self.discard(f"{self.modelName}: invalid step: t = {current_time!r} s, h = {step_size!r} s")
        if self._time is not None and not same_time(current_time, self._time):
            return self.discard(f"{self.modelName}: fmi2DoStep at t = {current_time!r} s, but the FMU is at "
                                f"t = {self._time!r} s (FMI 2.0: a step starts where the last one ended; "
                                "go back with fmi2SetFMUstate)")
        try:
            if not self.advance(current_time, current_time + step_size):
                return False
        except Exception as exc:  # noqa: BLE001 - nothing may reach pythonfmu's C++
            self._failure = f"{self.modelName}: internal error at t = {current_time!r} s: {type(exc).__name__}: {exc}"
            return self.discard(self._failure)
        self._time = current_time + step_size
        if not self._outputs_finite():
            bad = [name for name, get in self._checked_outputs if not is_finite_number(get())]
            self._failure = (f"{self.modelName}: non-finite output {', '.join(bad)} at t = {self._time!r} s "
                             "(parameters or inputs outside what the model can compute)")
            return self.discard(self._failure)
        return True

    def _outputs_finite(self) -> bool:
        """Every Real output but :attr:`nan_outputs` is a finite number (their slots resolved once)."""
        if self._checked_outputs is None:
            checked = [vr for vr, v in self.vars.items() if isinstance(v, Real)
                       and v.causality == Fmi2Causality.output and v.name not in self.nan_outputs]
            self._checked_outputs = [(self.vars[vr].name, self.vars[vr].getter) for vr in checked]
            slotted = all(vr in self._slots for vr in checked)
            self._checked_slots = (tuple(zip(*(self._slots[vr] for vr in checked))) or ((), ())) if slotted else None
        try:
            if self._checked_slots is None:
                return all(isfinite(get()) for _, get in self._checked_outputs)
            return all(map(isfinite, map(getitem, *self._checked_slots)))
        except TypeError:  # not a number
            return False

    # -- typed get/set (exception-safe): pythonfmu's own versions raise on a value
    # reference of the wrong type or an unknown one, which would reach its C++
    def _host_error(self, call: str, exc: Exception) -> None:
        self._failure = f"{self.modelName}: {call}: {type(exc).__name__}: {exc}"
        self.log_error(f"{self._failure}; every fmi2DoStep will return fmi2Discard")

    def _accessors(self, kind):
        """(conversion, {vr: getter}, {vr: setter}) of the variables of pythonfmu type ``kind``, built once:
        a get or set then costs no type check per value (pythonfmu's own loop does one)."""
        acc = self._typed.get(kind)
        if acc is None:
            typed = {vr: v for vr, v in self.vars.items() if isinstance(v, kind)}
            acc = self._typed[kind] = (_CONVERT[kind], {vr: v.getter for vr, v in typed.items()},
                                       {vr: v.setter for vr, v in typed.items() if v.setter is not None})
        return acc

    def _transfer(self, call: str, kind, vrs) -> Optional[tuple]:
        """(containers, keys) of the values of the references ``vrs`` for a typed get or set (``call``) now,
        built once per call, FMI state and references (a host passes the same ones every cycle); None if one
        of them is not of type ``kind`` or, for a set, may not be set now: the checking path then names it."""
        key = (call, self._fmi_state, tuple(vrs))
        transfer = self._transfers.get(key, False)
        if transfer is False:
            setting = call.startswith("fmi2Set")
            ok = all(isinstance(self.vars.get(vr), kind) and vr in self._slots
                     and (not setting or (self.vars[vr].setter is not None and self._may_set(vr))) for vr in key[2])
            transfer = tuple(zip(*(self._slots[vr] for vr in key[2]))) or ((), ()) if ok else None
            if len(self._transfers) >= 256:  # a host passing ever other references: keep it bounded
                self._transfers.clear()
            self._transfers[key] = transfer
        return transfer

    def _get(self, call: str, kind, vrs, default):
        try:
            transfer = self._transfer(call, kind, vrs)
            if transfer is not None:
                return list(map(_CONVERT[kind], map(getitem, *transfer)))
            conv, getters, _ = self._accessors(kind)
            try:
                return [conv(getters[vr]()) for vr in vrs]
            except KeyError:  # a reference of another type or none: pythonfmu's loop raises naming it
                return getattr(Fmi2Slave, f"get_{kind.__name__.lower()}")(self, vrs)
        except Exception as exc:  # noqa: BLE001 - nothing may reach pythonfmu's C++
            self._host_error(call, exc)
            return [default] * len(vrs)

    def _set(self, call: str, kind, vrs, values) -> None:
        try:
            transfer = self._transfer(call, kind, vrs)
            if transfer is not None:
                for _ in map(setitem, *transfer, values):
                    pass
                return
            vrs, values = list(vrs), list(values)
            settable = self._settable.get(self._fmi_state)
            if settable is None:
                settable = self._settable[self._fmi_state] = frozenset(
                    vr for vr in self.vars if self._may_set(vr))
            if not settable.issuperset(vrs):
                allowed = [self._may_set(vr) for vr in vrs]  # KeyError for an unknown reference
                names = [self.vars[vr].name for vr, ok in zip(vrs, allowed) if not ok]
                self.log_error(f"{self.modelName}: {call}: {', '.join(names)} may not be set in state "
                               f"{self._fmi_state} (FMI 2.0 section 4.2.4); ignored")
                vrs = [vr for vr, ok in zip(vrs, allowed) if ok]
                values = [x for x, ok in zip(values, allowed) if ok]
            setters = self._accessors(kind)[2]
            try:
                for vr, value in zip(vrs, values):
                    setters[vr](value)
            except KeyError:  # a reference of another type: pythonfmu's loop raises naming it
                getattr(Fmi2Slave, f"set_{kind.__name__.lower()}")(self, vrs, values)
        except Exception as exc:  # noqa: BLE001 - nothing may reach pythonfmu's C++
            self._host_error(call, exc)

    def _may_set(self, vr) -> bool:
        v = self.vars[vr]  # KeyError for an unknown value reference: a host error (see _set)
        return may_set(getattr(v.causality, "name", "local"), getattr(v.variability, "name", "continuous"),
                       getattr(v.initial, "name", None), self._fmi_state)

    def get_real(self, vrs):
        return self._get("fmi2GetReal", Real, vrs, math.nan)

    def get_integer(self, vrs):
        return self._get("fmi2GetInteger", Integer, vrs, 0)

    def get_boolean(self, vrs):
        return self._get("fmi2GetBoolean", Boolean, vrs, False)

    def get_string(self, vrs):
        return self._get("fmi2GetString", String, vrs, "")

    def set_real(self, vrs, values):
        self._set("fmi2SetReal", Real, vrs, values)

    def set_integer(self, vrs, values):
        self._set("fmi2SetInteger", Integer, vrs, values)

    def set_boolean(self, vrs, values):
        self._set("fmi2SetBoolean", Boolean, vrs, values)

    def set_string(self, vrs, values):
        self._set("fmi2SetString", String, vrs, values)

    # -- FMU state (exception-safe, see "State contract" in the module doc) ------
    def _get_fmu_state(self) -> Dict[str, Any]:
        try:
            state = {
                "format": STATE_FORMAT,
                "model": self.modelName,
                "variables": {v.name: v.getter() for v in self.vars.values()},
                "slave": {"start_time": self.start_time, "failure": self._failure,
                          "fmi_state": self._fmi_state, "time": self._time},
                "internal": self.model_state(),
            }
            # a deep copy in exactly the types a serialized state comes back with
            return json.loads(json.dumps(state))
        except Exception as exc:  # noqa: BLE001 - nothing may reach pythonfmu's C++
            reason = f"{self.modelName}: fmi2GetFMUstate failed: {type(exc).__name__}: {exc}"
            self.log_error(f"{reason}; the state returned is marked invalid")
            return {"format": STATE_FORMAT, "model": self.modelName, "invalid": reason}

    def _set_fmu_state(self, state: Dict[str, Any]) -> None:
        try:
            if not isinstance(state, dict) or state.get("format") != STATE_FORMAT:
                raise ValueError("not an FMU state of rcci-cosim "
                                 f"(format {state.get('format') if isinstance(state, dict) else type(state).__name__!r})")
            if "invalid" in state:
                raise ValueError(f"the state is invalid: {state['invalid']}")
            if state.get("model") != self.modelName:
                raise ValueError(f"the state belongs to FMU {state.get('model')!r}, not {self.modelName!r}")
            variables = state["variables"]
            by_name = {v.name: v for v in self.vars.values()}
            if set(variables) != set(by_name):
                raise ValueError(f"the state's variables differ from this FMU's: missing "
                                 f"{sorted(set(by_name) - set(variables))}, unknown {sorted(set(variables) - set(by_name))}")
            slave = state["slave"]
            start_time = float(slave["start_time"])
            failure = slave["failure"]
            fmi_state = slave.get("fmi_state", STEP_COMPLETE)
            if fmi_state not in (INSTANTIATED, INITIALIZATION, STEP_COMPLETE, TERMINATED):
                raise ValueError(f"unknown FMI state {fmi_state!r}")
            t = slave.get("time")
            t = None if t is None else float(t)
            for name, value in variables.items():
                by_name[name].setter(value)
            self.start_time = start_time
            self.restore_model_state(state["internal"])
            self._failure = None if failure is None else str(failure)
            self._fmi_state, self._time = fmi_state, t
        except Exception as exc:  # noqa: BLE001 - nothing may reach pythonfmu's C++
            self._failure = f"{self.modelName}: fmi2SetFMUstate failed: {type(exc).__name__}: {exc}"
            self.log_error(f"{self._failure}; every fmi2DoStep will return fmi2Discard")

    @staticmethod
    def _fmu_state_to_bytes(state: Dict[str, Any]) -> bytes:
        try:
            return json.dumps(state).encode("utf-8")
        except Exception as exc:  # noqa: BLE001 - nothing may reach pythonfmu's C++
            return json.dumps({"format": STATE_FORMAT, "invalid": f"serialization failed: "
                               f"{type(exc).__name__}: {exc}"}).encode("utf-8")

    @staticmethod
    def _fmu_state_from_bytes(state: bytes) -> Dict[str, Any]:
        try:
            return json.loads(bytes(state).decode("utf-8"))
        except Exception as exc:  # noqa: BLE001 - nothing may reach pythonfmu's C++
            return {"format": STATE_FORMAT, "invalid": f"deserialization failed: {type(exc).__name__}: {exc}"}

    # -- logging ---------------------------------------------------------------
    def log_warning(self, message: str) -> None:
        self.log(message, Fmi2Status.warning)

    def log_error(self, message: str) -> None:
        self.log(message, Fmi2Status.error)

    def discard(self, message: str) -> bool:
        """Log ``message`` as an error and return False (becomes fmi2Discard)."""
        self.log_error(message)
        return False

    # -- modelDescription.xml --------------------------------------------------
    def to_xml(self, model_options: Dict[str, str] = dict()) -> Element:  # noqa: B006 (pythonfmu's signature)
        root = super().to_xml(model_options)
        index = {}  # variable name -> 1-based index in ModelVariables
        by_name = {v.name: v for v in self.vars.values()}
        for i, sv in enumerate(root.find("ModelVariables").findall("ScalarVariable"), start=1):
            name = sv.get("name")
            index[name] = i
            if name in self._units:
                sv[0].set("unit", self._units[name])
            if sv[0].tag == "Real" and sv[0].get("start") is not None:
                # pythonfmu writes "%.16g", which does not always give back the float the FMU starts at
                sv[0].set("start", _xml_real(by_name[name].start, sv[0].get("start")))

        used = sorted(set(self._units.values()))
        if used:
            definitions = Element("UnitDefinitions")
            for name in used:
                unit = SubElement(definitions, "Unit", {"name": name})
                SubElement(unit, "BaseUnit", {k: _xml_number(v) for k, v in UNIT_DEFINITIONS[name].items()})
            position = list(root).index(root.find("CoSimulation")) + 1
            root.insert(position, definitions)

        structure = root.find("ModelStructure")
        outputs = [v.name for v in self.vars.values()
                   if v.causality == Fmi2Causality.output and v.initial != Fmi2Initial.exact]
        for unknown in structure.iter("Unknown"):
            unknown.set("dependencies", "")  # no direct feedthrough while stepping
        if outputs:
            deps = " ".join(str(index[name]) for name in self.initial_dependencies)
            initial = SubElement(structure, "InitialUnknowns")
            for name in outputs:
                SubElement(initial, "Unknown", {"index": str(index[name]), "dependencies": deps})
        return root


def _xml_real(value, written: str) -> str:
    """A Real start value as XML: pythonfmu's text if it reads back as ``value``, else the shortest exact one."""
    return written if float(written) == float(value) else repr(float(value))


def _xml_number(value: float) -> str:
    return str(int(value)) if float(value).is_integer() and abs(value) < 1e15 else repr(float(value))
