"""``rcci-cosim fuzz``: seeded random FMI 2.0 call sequences against any co-simulation FMU.

A robustness check of an FMU, ours or a third party's, before a long campaign
or a regression: does it survive what masters do to it?

How it runs
-----------
Sequence ``i`` of a run with seed ``S`` is generated from ``random.Random(
"S/class/i")`` alone, so a seed and an index reproduce it. The classes
(round robin over the sequences):

``lifecycle``
    legal life cycles (instantiate, optional reset and second run, terminate,
    free) with random inputs and parameters, among them NaN, +-inf, huge,
    tiny and subnormal values, out-of-range integers and long strings;
``steps``
    legal life cycles with odd step sizes: fractions of a cycle (down to
    1e-9 cycles), just under and over one cycle, many cycles (up to 100),
    a step too small to change the time; and the illegal ones: zero,
    negative, NaN, inf;
``order``
    a legal life cycle with illegal calls inserted at random places: doStep
    before or during initialization, after terminate or after a discarded
    step; set or get in the wrong state, setup or enter twice, exit without
    enter, terminate twice, a communication point that is not the current
    time; plus reset in the middle (legal);
``refs``
    value references the FMU does not have (the largest + 1, 2^32 - 1,
    random), a value reference of another type (fmi2SetReal on an Integer,
    fmi2GetBoolean on a Real...), Boolean values other than 0 and 1,
    setting outputs and fixed parameters while stepping, empty and repeated
    value-reference lists;
``state``
    fmi2GetFMUstate/fmi2SetFMUstate/fmi2FreeFMUstate, serialization and
    deserialization at odd times (before and during initialization, after a
    discarded step, after terminate and reset, a state from the future or the
    past, a state of an earlier life cycle of the instance), and
    deserialization of bytes that are no state (illegal). Only when the FMU
    declares ``canGetAndSetFMUstate`` (``canSerializeFMUstate``).

The sequences run in a child process (``python -m cosim.tools.fuzz --worker``), a
batch per child: one child runs sequences until one crashes it or hangs, and
a new child takes the next sequence. The child reports every call over a pipe
before and after making it, so the parent knows which call crashed or hung.

What counts as a finding (exit status 1)
----------------------------------------
The FMI 2.0 standard, section 4.2.4 ("State Machine of Calling Sequence
from Master to Slave", figure and table of the co-simulation functions
allowed in each state), defines which call is legal when: the states
instantiated, initialization mode, stepComplete, stepFailed (after fmi2Discard
from fmi2DoStep), terminated, error, fatal. The worker follows that machine
(:class:`Machine`), with the conditions of the table on fmi2SetXXX
(instantiated: variables with initial exact or approx; initialization mode:
initial exact or inputs; stepComplete: inputs and tunable parameters only),
section 4.2.2 (fmi2DoStep: communicationStepSize > 0 and
currentCommunicationPoint the FMU's current time, unless a state was just
restored) and the model description (a value reference the FMU has, of the
type of the function).

* **host crash**: the child died (a signal, or an exit) inside an FMI call.
  Legal or not, a call must not take the master down: FMI 2.0 lets an FMU
  answer any problem with fmi2Error or fmi2Fatal (2.1.3), and the
  Modelica Reference FMUs check the state machine in every function.
* **hang**: one call did not return within ``--timeout`` seconds.
* **non-finite output after legal calls**: fmi2GetReal returned NaN or +-inf
  for an output although every call so far was legal, answered fmi2OK or
  fmi2Warning, and the FMU logged no error. The master then has no way to know
  the value is unusable (a NaN input the FMU accepts with OK and passes on
  counts: the FMU should have said fmi2Discard or fmi2Error).

After an fmi2SetFMUstate the master's state machine is the one the FMU state
was taken in (the FMU restores its calling-sequence state with the rest, as
ours and the Modelica Reference FMUs do).

Reported but not findings (exit status 0):

* **illegal calls answered with OK**: the standard leaves the behaviour
  undefined, and a silent OK is the most common answer; we count them per
  class because a master cannot rely on the FMU to catch its mistakes.
  Illegal calls answered with fmi2Error (or fmi2Fatal), the answer of an FMU
  that checks the calling sequence (a native FMU can; a pythonfmu one cannot),
  are counted too (``illegal->Error``).

Never generated, because they are the master's undefined behaviour and no FMU
can defend itself against them: any call after fmi2FreeInstance or after
fmi2Fatal, a null or dangling component or FMU state pointer, a state restored
after fmi2FreeFMUstate, and a state of another FMU.

Replay
------
Every failing sequence is written to ``<out>/<FMU>-<class>-<seed>-<index>.json``
(the calls, the finding, the FMU's SHA-256; numbers in Python's JSON, so NaN
and Infinity appear as such). ``rcci-cosim fuzz FMU --replay FILE`` runs it
alone in a fresh child and prints every call, its status and the FMU's log
lines. A sequence that fails only after others in the same child (state left
behind in the process) replays as passing; the report says so.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import random
import select
import signal
import subprocess
import sys
import time
from ctypes import byref, c_size_t, create_string_buffer
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Sequence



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

CLASSES = ("lifecycle", "steps", "order", "refs", "state")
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

REAL_SPECIAL = [math.nan, math.inf, -math.inf, 1.7976931348623157e308, -1.7976931348623157e308, 1e300, -1e300,
                1e-300, 2.2250738585072014e-308, 5e-324, -5e-324, 0.0, -0.0, 1e15, -1e15]
INT_SPECIAL = [0, -1, 1, 2 ** 31 - 1, -2 ** 31, 10 ** 6, -10 ** 6]
STR_SPECIAL = ["", " ", "x" * 5000, "\u00fc\u00df\u20ac", "None", "nan", "0", "qp", "socp"]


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


# -- sequence generation ---------------------------------------------------------------
class Generator:
    """Random calls for one sequence; tracks the time a legal master would be at."""

    def __init__(self, target: Target, rng: random.Random):
        self.t, self.rng = target, rng
        self.calls: List[list] = []
        self.time = 0.0

    # values
    def value(self, v, special: float):
        kind, rng = _kind(v.type), self.rng
        if kind == "Real":
            if rng.random() < special:
                return rng.choice(REAL_SPECIAL)
            start = float(v.start) if _is_number(v.start) else 0.0
            lo = float(v.min) if _is_number(v.min) else None
            hi = float(v.max) if _is_number(v.max) else None
            if lo is not None and hi is not None and rng.random() < 0.5:
                return rng.uniform(lo, hi)
            return start * rng.uniform(0.5, 1.5) + rng.gauss(0.0, 1.0)
        if kind == "Integer":
            if rng.random() < special:
                return rng.choice(INT_SPECIAL)
            start = int(float(v.start)) if _is_number(v.start) else 0
            return start + rng.randint(-3, 3)
        if kind == "Boolean":
            return rng.randint(0, 1)
        if rng.random() < special:
            return rng.choice(STR_SPECIAL)
        return str(v.start) if v.start is not None else ""

    def set(self, variables, special: float = 0.2, k: Optional[int] = None) -> None:
        if not variables:
            return
        chosen = self.rng.sample(variables, k or self.rng.randint(1, len(variables)))
        for kind in TYPES:
            group = [v for v in chosen if _kind(v.type) == kind]
            if group:
                self.calls.append(["set", kind, [v.valueReference for v in group],
                                   [self.value(v, special) for v in group]])

    def get_outputs(self) -> None:
        for kind in TYPES:
            outs = self.t.of({"output"}, kind)
            if outs and (kind == "Real" or self.rng.random() < 0.3):
                self.calls.append(["get", kind, [v.valueReference for v in outs]])

    def setup(self) -> None:
        self.time = self.rng.choice([0.0, 0.0, 0.0, 1.5, -3.0, 1e3])
        self.calls.append(["setup", self.time, None])

    def start(self, special: float = 0.2) -> None:
        """Instantiated -> stepComplete; one or two random parameters, random inputs."""
        params = [v for v in self.t.of({"parameter"}) if settable(v, INSTANTIATED)]
        if params and self.rng.random() < 0.5:
            self.set(params, special, k=min(len(params), self.rng.randint(1, 2)))
        self.setup()
        self.calls.append(["enter"])
        if self.rng.random() < 0.7:
            self.set(self.t.of({"input"}, settable_in=INIT), special)
        if params and self.rng.random() < 0.2:
            self.set([v for v in params if settable(v, INIT)], special, k=1)
        self.calls.append(["exit"])
        self.get_outputs()

    def step(self, h: Optional[float] = None, special: float = 0.2) -> None:
        if self.rng.random() < 0.8:
            self.set(self.t.of({"input"}), special)
        h = self.t.cycle if h is None else h
        self.calls.append(["step", self.time, h])
        if math.isfinite(h) and h > 0:
            self.time = self.time + h
        self.get_outputs()

    def finish(self) -> None:
        if self.rng.random() < 0.85:
            self.calls.append(["terminate"])
        if self.rng.random() < 0.9:
            self.calls.append(["free"])


def generate(target: Target, cls: str, seed: int, index: int) -> List[list]:
    """The calls of sequence ``index`` of class ``cls`` for ``seed`` (reproducible)."""
    rng = random.Random(f"{seed}/{cls}/{index}")
    g = Generator(target, rng)
    return {"lifecycle": _lifecycle, "steps": _steps, "order": _order, "refs": _refs, "state": _state}[cls](g)


def _lifecycle(g: Generator) -> List[list]:
    rng = g.rng
    for run in range(rng.choice([1, 1, 1, 2])):
        if run:
            g.calls.append(["reset"])
        g.start(special=0.25)
        for _ in range(rng.randint(1, 25)):
            g.step(special=0.1)
        if run == 0 and rng.random() < 0.5:
            g.calls.append(["terminate"])
    g.finish()
    return g.calls


STEP_FACTORS = [1e-9, 1e-3, 0.1, 0.37, 0.5, 0.999999, 1.0, 1.0, 1.000001, 1.5, 2.0, 7.0, 50.0, 100.0]
ILLEGAL_STEPS = [0.0, -1.0, -1e-12, math.nan, math.inf, -math.inf]


def _steps(g: Generator) -> List[list]:
    rng = g.rng
    g.start(special=0.05)
    for _ in range(rng.randint(1, 20)):
        r = rng.random()
        if r < 0.15:
            h = rng.choice(ILLEGAL_STEPS) * (g.t.cycle if rng.random() < 0.5 else 1.0)
        elif r < 0.2:
            h = abs(g.time) * 1e-17 + 1e-300  # positive, too small to change a double time
        else:
            h = rng.choice(STEP_FACTORS) * g.t.cycle
        g.step(h, special=0.05)
    g.finish()
    return g.calls


def _order(g: Generator) -> List[list]:
    rng = g.rng
    g.start(special=0.05)
    for _ in range(rng.randint(2, 12)):
        g.step(special=0.05)
    g.calls.append(["terminate"])
    g.calls.append(["free"])
    # insert 1..4 out-of-order calls at random places (before the final free)
    inputs = g.t.of({"input"})
    for _ in range(rng.randint(1, 4)):
        pos = rng.randint(0, len(g.calls) - 1)
        choice = rng.choice(["step", "step", "set", "get", "setup", "enter", "exit", "terminate", "reset",
                             "timejump"])
        t = _time_before(g.calls, pos)
        if choice == "step":
            call = ["step", t, g.t.cycle]
        elif choice == "timejump":
            call = ["step", t + rng.choice([-1.0, -0.5, 0.5, 3.0, 1e6]) * g.t.cycle, g.t.cycle]
        elif choice == "set" and inputs:
            v = rng.choice(inputs)
            call = ["set", _kind(v.type), [v.valueReference], [g.value(v, 0.2)]]
        elif choice == "get":
            outs = g.t.of({"output"}, "Real") or g.t.vars
            call = ["get", _kind(outs[0].type), [v.valueReference for v in outs if v.type == outs[0].type]]
        elif choice == "setup":
            call = ["setup", rng.choice([0.0, 5.0]), rng.choice([None, -1.0])]
        else:
            call = [choice] if choice != "set" else ["reset"]
        g.calls.insert(pos, call)
    return g.calls


def _time_before(calls, pos) -> float:
    """The time a legal master would step from at position ``pos``."""
    t = 0.0
    for c in calls[:pos]:
        if c[0] == "setup":
            t = c[1]
        elif c[0] == "step" and math.isfinite(c[2]) and c[2] > 0:
            t = c[1] + c[2]
    return t


def _refs(g: Generator) -> List[list]:
    rng, t = g.rng, g.t
    g.start(special=0.05)
    bad_vrs = [t.max_vr + 1, t.max_vr + 1000, 2 ** 32 - 1, 2 ** 31, rng.randint(t.max_vr + 2, 2 ** 32 - 2)]
    for _ in range(rng.randint(2, 8)):
        g.step(special=0.05)
        r = rng.random()
        kind = rng.choice(TYPES)
        if r < 0.3:  # unknown value reference
            vrs = [rng.choice(bad_vrs)]
            if t.vrs[kind] and rng.random() < 0.5:
                vrs.append(rng.choice(t.vrs[kind]))
            call = ["get", kind, vrs] if rng.random() < 0.5 else ["set", kind, vrs, [_any_value(kind, rng)
                                                                                     for _ in vrs]]
        elif r < 0.6:  # a value reference of another type
            others = [v for v in t.vars if _kind(v.type) != kind]
            if not others:
                continue
            v = rng.choice(others)
            call = (["get", kind, [v.valueReference]] if rng.random() < 0.5
                    else ["set", kind, [v.valueReference], [_any_value(kind, rng)]])
        elif r < 0.75:  # outputs and fixed parameters while stepping
            pool = [v for v in t.vars if v.causality in ("output", "parameter", "local")
                    and not settable(v, STEP_COMPLETE)]
            if not pool:
                continue
            v = rng.choice(pool)
            call = ["set", _kind(v.type), [v.valueReference], [g.value(v, 0.2)]]
        elif r < 0.85:  # Boolean values other than fmi2True/fmi2False
            bools = t.of({"input", "parameter"}, "Boolean")
            if not bools:
                continue
            call = ["set", "Boolean", [bools[0].valueReference], [rng.choice([2, -1, 255])]]
        else:  # empty and repeated lists (legal)
            outs = t.of({"output"}, "Real")
            call = ["get", "Real", []] if not outs or rng.random() < 0.4 else \
                ["get", "Real", [outs[0].valueReference] * rng.randint(2, 5)]
        g.calls.append(call)
    g.step(special=0.0)
    g.finish()
    return g.calls


def _any_value(kind: str, rng: random.Random):
    return {"Real": rng.choice(REAL_SPECIAL + [1.0]), "Integer": rng.choice(INT_SPECIAL),
            "Boolean": rng.randint(0, 1), "String": rng.choice(STR_SPECIAL)}[kind]


def _state(g: Generator) -> List[list]:
    rng, t = g.rng, g.t
    if not t.can_state:
        return _lifecycle(g)
    n_states, n_blobs = 0, 0

    def snapshot():
        nonlocal n_states, n_blobs
        g.calls.append(["getstate"])
        n_states += 1
        if t.can_serialize and rng.random() < 0.5:
            g.calls.append(["serialize", n_states - 1])
            n_blobs += 1
            if rng.random() < 0.7:
                g.calls.append(["deserialize", n_blobs - 1])
                n_states += 1

    def restore():
        if n_states and rng.random() < 0.8:
            g.calls.append(["setstate", rng.randrange(n_states)])
        if t.can_serialize and rng.random() < 0.15:
            junk = bytes(rng.randrange(256) for _ in range(rng.choice([0, 1, 16, 300])))
            g.calls.append(["deserialize", -1, junk.hex()])

    if rng.random() < 0.4:
        snapshot()  # instantiated
    if rng.random() < 0.3:
        g.set(t.of(settable_in=INSTANTIATED), 0.1)
    g.setup()
    g.calls.append(["enter"])
    if rng.random() < 0.3:
        snapshot()  # initialization mode
    g.calls.append(["exit"])
    for _ in range(rng.randint(2, 15)):
        r = rng.random()
        if r < 0.25:
            snapshot()
        elif r < 0.45:
            restore()
        elif r < 0.5 and n_states:
            g.calls.append(["freestate", rng.randrange(n_states)])
        elif r < 0.55:
            g.calls.append(["reset"])
            g.setup()
            g.calls.append(["enter"])
            g.calls.append(["exit"])
        g.step(special=0.1 if rng.random() < 0.3 else 0.0)
    if rng.random() < 0.5:
        g.calls.append(["terminate"])
        snapshot()
        restore()
    g.finish()
    return g.calls


def _is_number(x) -> bool:
    try:
        float(x)
        return True
    except (TypeError, ValueError):
        return False


# -- the worker: executes sequences in this process ------------------------------------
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


class Worker:
    """Runs sequences on one FMU file in this process; reports each call to ``emit``."""

    def __init__(self, path, emit):
        self.path = Path(path)
        self.target = Target(read_fmi2(self.path))
        self.emit = emit

    def run(self, calls: Sequence[list]) -> None:
        from cosim.fmi.fmu_io import FMUInstance

        emit = self.emit
        emit({"i": -1, "call": ["instantiate"]})
        t0 = time.perf_counter()
        try:
            inst = FMUInstance(self.path, instance_name=f"fuzz_{self.target.model_name}", logging_on=True)
        except Exception as exc:  # a failed fmi2Instantiate is an answer, not a crash
            emit({"i": -1, "status": 3, "legal": True, "error": str(exc), "s": time.perf_counter() - t0})
            emit({"done": True})
            return
        emit({"i": -1, "status": 0, "legal": True, "s": time.perf_counter() - t0})
        m = Machine(self.target)
        states: list = []  # [fmi2FMUstate or None (freed), machine state when taken]
        blobs: List[bytes] = []
        try:
            for i, call in enumerate(calls):
                if m.state in (FATAL, FREED):
                    break
                if call[0] in ("setstate", "freestate", "serialize") and not (
                        0 <= call[1] < len(states) and states[call[1]][0] is not None):
                    emit({"i": i, "call": call, "skipped": "no such state"})
                    continue
                if call[0] == "deserialize" and call[1] >= len(blobs):
                    emit({"i": i, "call": call, "skipped": "no such serialized state"})
                    continue
                legal = m.legal(call)
                emit({"i": i, "call": call, "legal": legal, "state": m.state})
                mark = len(inst.log)
                t0 = time.perf_counter()
                status, values = self._call(inst, call, states, blobs, m)
                elapsed = time.perf_counter() - t0
                logged_error = any(label in ("ERROR", "FATAL") for label, _ in inst.log[mark:])
                report = {"i": i, "status": status, "legal": legal, "s": elapsed}
                if logged_error:
                    report["logged_error"] = True
                if inst.log[mark:]:
                    report["log"] = [f"[{label}] {text.strip()}"[:300] for label, text in inst.log[mark:][-3:]]
                if legal and status <= 1 and not logged_error and m.clean and call[0] == "get" \
                        and call[1] == "Real":
                    bad = [self.target.by_vr[("Real", vr)].name for vr, x in zip(call[2], values)
                           if self.target.by_vr[("Real", vr)].causality == "output" and not math.isfinite(x)]
                    if bad:
                        report["nonfinite"] = sorted(set(bad))
                if not legal or status > 1 or logged_error:
                    m.clean = False
                m.after(call, status, legal)
                emit(report)
            if m.state not in (FATAL, FREED):
                emit({"i": len(calls), "call": ["free"], "legal": True, "state": m.state, "cleanup": True})
                t0 = time.perf_counter()
                inst.free_instance()
                emit({"i": len(calls), "status": 0, "legal": True, "s": time.perf_counter() - t0})
        finally:
            if m.state == FATAL:
                inst.fatal = True
            inst.close()
        emit({"done": True})

    def _call(self, inst, call, states, blobs, m):
        """Make one FMI call; returns (status, values read or None)."""
        from fmpy.fmi2 import fmi2Boolean, fmi2FMUstate, fmi2Integer, fmi2Real, fmi2String, fmi2ValueReference

        op, fn, c = call[0], inst.function, inst.component
        if op == "setup":
            t0, stop = call[1], call[2]
            return fn("fmi2SetupExperiment")(c, 0, 0.0, t0, 0 if stop is None else 1,
                                             0.0 if stop is None else stop), None
        if op in ("enter", "exit", "terminate", "reset"):
            name = {"enter": "fmi2EnterInitializationMode", "exit": "fmi2ExitInitializationMode",
                    "terminate": "fmi2Terminate", "reset": "fmi2Reset"}[op]
            return fn(name)(c), None
        if op == "step":
            return fn("fmi2DoStep")(c, call[1], call[2], 1), None
        if op in ("set", "get"):
            kind, vrs = call[1], call[2]
            ctype = {"Real": fmi2Real, "Integer": fmi2Integer, "Boolean": fmi2Boolean, "String": fmi2String}[kind]
            vr = (fmi2ValueReference * len(vrs))(*vrs)
            if op == "get":
                buf = (ctype * len(vrs))()
                status = fn(f"fmi2Get{kind}")(c, vr, len(vrs), buf)
                return status, list(buf)
            values = call[3]
            if kind == "String":
                values = [str(x).encode("utf-8") for x in values]
            elif kind in ("Integer", "Boolean"):
                values = [int(x) for x in values]
            buf = (ctype * len(vrs))(*values)
            return fn(f"fmi2Set{kind}")(c, vr, len(vrs), buf), None
        if op == "free":
            inst.free_instance()
            return 0, None
        if op == "getstate":
            state = fmi2FMUstate()
            status = fn("fmi2GetFMUstate")(c, byref(state))
            states.append([state if status <= 1 else None, m.state])
            return status, None
        if op == "setstate":
            state, taken_in = states[call[1]]
            status = fn("fmi2SetFMUstate")(c, state)
            if taken_in != m.state:
                m.clean = False  # the standard does not say which FMI state a restored state is in
                if status <= 1:  # ours and the Modelica Reference FMUs restore the one the state was taken in
                    m.state = taken_in
            m.time = None
            return status, None
        if op == "freestate":
            state = states[call[1]][0]
            status = fn("fmi2FreeFMUstate")(c, byref(state))
            states[call[1]][0] = None
            return status, None
        if op == "serialize":
            state = states[call[1]][0]
            size = c_size_t()
            status = fn("fmi2SerializedFMUstateSize")(c, state, byref(size))
            if status > 1:
                blobs.append(b"")
                return status, None
            buf = create_string_buffer(size.value)
            status = fn("fmi2SerializeFMUstate")(c, state, buf, size)
            blobs.append(buf.raw)
            return status, None
        if op == "deserialize":
            data = blobs[call[1]] if call[1] >= 0 else bytes.fromhex(call[2])
            buf = create_string_buffer(data, len(data)) if data else create_string_buffer(1)
            state = fmi2FMUstate()
            status = fn("fmi2DeSerializeFMUstate")(c, buf, len(data), byref(state))
            states.append([state if status <= 1 else None, m.state])
            return status, None
        raise ValueError(f"unknown call {op!r}")


def worker_main(fmu: str, fd: int) -> None:
    """Child process: read sequences (JSON lines) from stdin, report over ``fd``, until EOF."""
    import faulthandler

    from cosim.fmi.fmu_io import exit_process

    faulthandler.enable()
    out = os.fdopen(fd, "w", buffering=1)

    def emit(msg):
        out.write(json.dumps(msg) + "\n")
        out.flush()

    worker = Worker(fmu, emit)
    for line in sys.stdin:
        if line.strip():
            worker.run(json.loads(line)["calls"])
    out.close()
    exit_process(0)


# -- the parent: batches of sequences in child processes ---------------------------------
@dataclass
class ClassStats:
    sequences: int = 0
    calls: int = 0
    crashes: int = 0
    hangs: int = 0
    nonfinite: int = 0
    illegal: int = 0
    illegal_ok: int = 0
    illegal_ok_logged: int = 0  # of those, the FMU logged an error (pythonfmu FMUs cannot return one)
    illegal_error: int = 0  # illegal calls answered fmi2Error or fmi2Fatal (the standard's answer)
    slowest: float = 0.0  # [s] the longest call that returned


@dataclass
class Finding:
    kind: str  # "crash", "hang", "nonfinite"
    cls: str
    index: int
    call_index: int
    call: list
    detail: str
    file: Optional[Path] = None


@dataclass
class FuzzReport:
    fmu: Path
    seed: int
    sequences: int
    stats: Dict[str, ClassStats] = field(default_factory=dict)
    findings: List[Finding] = field(default_factory=list)
    illegal_ok_examples: Dict[str, str] = field(default_factory=dict)
    children: int = 0
    seconds: float = 0.0
    done: int = 0  # sequences run (fewer than ``sequences`` if interrupted)
    interrupted: bool = False

    @property
    def failed(self) -> bool:
        return bool(self.findings)


class _Child:
    """One worker process; ``run`` feeds it a sequence and collects its reports."""

    def __init__(self, fmu: Path, log_path: Path):
        r, w = os.pipe()
        self.log = open(log_path, "ab")
        self.proc = subprocess.Popen([sys.executable, "-m", "cosim.tools.fuzz", "--worker", str(fmu), "--fd", str(w)],
                                     stdin=subprocess.PIPE, stdout=self.log, stderr=self.log, pass_fds=(w,))
        os.close(w)
        self.fd = r
        self.buf = b""

    def send(self, calls) -> None:
        self.proc.stdin.write((json.dumps({"calls": calls}) + "\n").encode())
        self.proc.stdin.flush()

    def read(self, timeout: float):
        """The next report, None at EOF (the child died), "timeout" if none came in time."""
        deadline = time.monotonic() + timeout if timeout > 0 else None
        while b"\n" not in self.buf:
            wait = None if deadline is None else max(0.0, deadline - time.monotonic())
            ready, _, _ = select.select([self.fd], [], [], wait)
            if not ready:
                return "timeout"
            chunk = os.read(self.fd, 65536)
            if not chunk:
                return None
            self.buf += chunk
        line, self.buf = self.buf.split(b"\n", 1)
        return json.loads(line)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.wait()

    def wait(self) -> Optional[int]:
        try:
            code = self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            code = self.proc.wait()
        for f in (self.proc.stdin,):
            try:
                f.close()
            except Exception:
                pass
        os.close(self.fd)
        self.log.close()
        return code

    def close(self) -> None:
        try:
            self.proc.stdin.close()
        except Exception:
            pass
        self.wait()


def _death(code: Optional[int]) -> str:
    if code is None:
        return "died"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exited with status {code}"


def run_sequence(child: _Child, calls, timeout: float, on_report=None):
    """Run one sequence in ``child``; returns (outcome, last call report, reports).

    outcome: "done", "crash" (the child died) or "hang" (a call took longer than ``timeout``).
    """
    child.send(calls)
    reports, current = [], None
    while True:
        msg = child.read(timeout)
        if msg == "timeout":
            return "hang", current, reports
        if msg is None:
            return "crash", current, reports
        if msg.get("done"):
            return "done", current, reports
        if "call" in msg:
            current = msg
        reports.append(msg)
        if on_report is not None:
            on_report(msg)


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


def load_cycle(path: Path, cmap=None) -> Optional[float]:
    """One engine cycle [s] = 120 / N_e for an FMU with an engine-speed parameter (through the map)."""
    md = read_fmi2(path)
    names = {v.name: v for v in md.modelVariables}
    for role in ("plant", "controller"):
        link = (cmap or {}).get(role, {}).get("N_e")
        name = link.name if link is not None else "N_e"
        v = names.get(name)
        if v is not None and _is_number(v.start) and float(v.start) > 0:
            n_e = link.to_contract(float(v.start)) if link is not None else float(v.start)
            return 120.0 / n_e if n_e > 0 else None
    return None


def fuzz(fmu, *, sequences: int = 2000, seed: int = 0, timeout: float = 30.0, out_dir="results/fuzz",
         cmap=None, classes: Sequence[str] = CLASSES, progress=None) -> FuzzReport:
    """Run ``sequences`` sequences (round robin over ``classes``) against ``fmu``; see the module doc.

    ``<out_dir>/fuzz.json`` is rewritten every 20 sequences and at the end; a
    KeyboardInterrupt stops the run between sequences and returns what ran
    (``report.interrupted``).
    """
    fmu = Path(fmu)
    target = Target(read_fmi2(fmu), load_cycle(fmu, cmap))
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    sha = hashlib.sha256(fmu.read_bytes()).hexdigest()
    report = FuzzReport(fmu=fmu, seed=seed, sequences=sequences, stats={c: ClassStats() for c in classes})
    started = time.perf_counter()
    log_path = out_dir / f"{fmu.stem}-worker.log"
    log_path.write_bytes(b"")
    child = None
    try:
        for index in range(sequences):
            cls = classes[index % len(classes)]
            calls = generate(target, cls, seed, index)
            if child is None:
                child = _Child(fmu, log_path)
                report.children += 1
            outcome, current, reports = run_sequence(child, calls, timeout)
            st = report.stats[cls]
            st.sequences += 1
            for r in reports:
                if "status" in r:
                    st.calls += 1
                    st.slowest = max(st.slowest, r.get("s", 0.0))
                    if not r["legal"]:
                        st.illegal += 1
                        st.illegal_error += r["status"] >= 3
                        if r["status"] == 0:
                            st.illegal_ok += 1
                            st.illegal_ok_logged += bool(r.get("logged_error"))
                            call = calls[r["i"]] if 0 <= r["i"] < len(calls) else ["?"]
                            if not r.get("logged_error"):
                                report.illegal_ok_examples.setdefault(cls, _show(call, _state_of(reports, r["i"])))
                if r.get("nonfinite"):
                    st.nonfinite += 1
                    report.findings.append(Finding("nonfinite", cls, index, r["i"], calls[r["i"]],
                                                   "non-finite " + ", ".join(r["nonfinite"]) +
                                                   " after legal calls answered OK"))
                    break
            if outcome != "done":
                call = current["call"] if current else ["start"]
                if outcome == "crash":
                    st.crashes += 1
                    detail = f"the host {_death(child.wait())} in {_show(call)}"
                else:
                    st.hangs += 1
                    child.kill()
                    detail = f"{_fmi_name(call)} did not return within {timeout:g} s: {_show(call)}"
                child = None
                report.findings.append(Finding(outcome, cls, index, current["i"] if current else -1, call, detail))
            for f in report.findings:
                if f.index == index and f.file is None:
                    f.file = _save(out_dir, fmu, sha, seed, f, calls)
            report.done = index + 1
            if progress is not None:
                progress(index + 1, sequences)
            if report.done % 20 == 0:
                report.seconds = time.perf_counter() - started
                write_summary(report, out_dir / "fuzz.json")
    except KeyboardInterrupt:
        report.interrupted = True
        # Ctrl-C may land between counting a sequence in its class and in ``done``: the sequences that
        # ran are the ones counted per class, so the summary's counts always add up
        report.done = sum(st.sequences for st in report.stats.values())
        if child is not None:
            child.kill()
            child = None
    finally:
        if child is not None:
            child.close()
    report.seconds = time.perf_counter() - started
    write_summary(report, out_dir / "fuzz.json")
    return report


def _state_of(reports, i) -> str:
    for r in reports:
        if r.get("i") == i and "state" in r:
            return r["state"]
    return "?"


def _fmi_name(call) -> str:
    op = call[0]
    names = {"setup": "fmi2SetupExperiment", "enter": "fmi2EnterInitializationMode",
             "exit": "fmi2ExitInitializationMode", "step": "fmi2DoStep", "terminate": "fmi2Terminate",
             "reset": "fmi2Reset", "free": "fmi2FreeInstance", "getstate": "fmi2GetFMUstate",
             "setstate": "fmi2SetFMUstate", "freestate": "fmi2FreeFMUstate", "serialize": "fmi2SerializeFMUstate",
             "deserialize": "fmi2DeSerializeFMUstate", "instantiate": "fmi2Instantiate", "start": "start-up"}
    if op in ("set", "get"):
        return f"fmi2{op.capitalize()}{call[1]}"
    return names.get(op, op)


def _show(call, state: str = "") -> str:
    args = ", ".join(_short(a) for a in call[2 if call[0] in ("set", "get") else 1:])
    return f"{_fmi_name(call)}({args})" + (f" in state {state}" if state else "")


def _short(a) -> str:
    s = json.dumps(a) if not isinstance(a, float) else repr(a)
    return s if len(s) <= 40 else s[:37] + "..."


def _save(out_dir: Path, fmu: Path, sha: str, seed: int, f: Finding, calls) -> Path:
    path = out_dir / f"{fmu.stem}-{f.cls}-{seed}-{f.index}.json"
    path.write_text(json.dumps({
        "format": "rcci-cosim-fuzz-sequence/1", "fmu": str(fmu), "sha256": sha, "seed": seed, "class": f.cls,
        "index": f.index, "finding": {"kind": f.kind, "call_index": f.call_index, "call": f.call,
                                      "detail": f.detail},
        "calls": calls}, indent=1) + "\n")
    return path


def replay(fmu, sequence_file, timeout: float = 30.0, stream=None, log_path=None) -> str:
    """Run one saved sequence alone in a fresh child, printing every call.

    Returns the outcome: "done", "crash", "hang" or "nonfinite". The child's own
    output goes to ``log_path`` (default: beside the sequence file).
    """
    stream = stream or sys.stdout
    try:
        data = json.loads(Path(sequence_file).read_text())
        calls = data["calls"]
        if not isinstance(calls, list):
            raise TypeError
    except (ValueError, KeyError, TypeError):  # JSONDecodeError and UnicodeDecodeError are ValueErrors
        raise ValueError(f"{sequence_file}: not a saved fuzz sequence (a JSON file with \"calls\", "
                         "as <out>/<FMU>-<class>-<seed>-<index>.json)") from None
    fmu = Path(fmu)
    log_path = Path(log_path) if log_path else Path(sequence_file).with_suffix(".worker.log")
    child = _Child(fmu, log_path)

    def show(msg):
        if "call" in msg:
            tag = "" if msg.get("legal", True) else "  [illegal]"
            stream.write(f"{msg['i']:4d} {_show(msg['call'], msg.get('state', ''))}{tag}"
                         + (f"  skipped: {msg['skipped']}" if "skipped" in msg else "") + "\n")
        elif "status" in msg:
            stream.write(f"       -> {STATUS[msg['status']] if 0 <= msg['status'] < 6 else msg['status']}"
                         f" ({msg['s'] * 1e3:.1f} ms)" + (f"  NON-FINITE {', '.join(msg['nonfinite'])}"
                                                         if msg.get("nonfinite") else "") + "\n")
            for line in msg.get("log", []):
                stream.write(f"          {line}\n")
        stream.flush()

    outcome, current, reports = run_sequence(child, calls, timeout, on_report=show)
    if outcome == "crash":
        stream.write(f"CRASH: the host {_death(child.wait())} in {_fmi_name(current['call'])}\n")
    elif outcome == "hang":
        child.kill()
        stream.write(f"HANG: {_fmi_name(current['call'])} did not return within {timeout:g} s\n")
    else:
        child.close()
        if any(r.get("nonfinite") for r in reports):
            outcome = "nonfinite"
    stream.write(f"outcome: {outcome} (recorded: {data.get('finding', {}).get('kind', '?')})"
                 + (f"; the child's output is in {log_path}" if outcome in ("crash", "hang") else "") + "\n")
    return outcome


def format_report(r: FuzzReport) -> str:
    ran = f"{r.done} of {r.sequences} sequences (interrupted)" if r.interrupted else f"{r.done} sequences"
    lines = [f"fuzz {r.fmu.name}: {ran}, seed {r.seed}, {r.seconds:.0f} s, {r.children} child process(es)",
             f"  {'class':<10} {'sequences':>9} {'calls':>7} {'crashes':>7} {'hangs':>5} {'non-finite':>10} "
             f"{'illegal':>7} {'illegal->OK':>11} {'(error logged)':>14} {'illegal->Error':>14} {'slowest':>8}"]
    for cls, s in r.stats.items():
        lines.append(f"  {cls:<10} {s.sequences:>9} {s.calls:>7} {s.crashes:>7} {s.hangs:>5} {s.nonfinite:>10} "
                     f"{s.illegal:>7} {s.illegal_ok:>11} {s.illegal_ok_logged:>14} {s.illegal_error:>14} "
                     f"{s.slowest:>7.2f}s")
    for cls, example in r.illegal_ok_examples.items():
        lines.append(f"  illegal call answered OK, no error logged ({cls}), e.g. {example}")
    for f in r.findings:
        lines.append(f"  FINDING {f.kind} [{f.cls} #{f.index}, call {f.call_index}]: {f.detail}; "
                     f"replay: rcci-cosim fuzz {r.fmu} --replay {f.file}")
    lines.append("result: " + (f"{len(r.findings)} finding(s)" if r.findings else
                               "no crash, no hang, no non-finite output after legal calls"))
    return "\n".join(lines)


def write_summary(r: FuzzReport, path: Path) -> Path:
    path.write_text(json.dumps({
        "fmu": str(r.fmu), "seed": r.seed, "sequences": r.sequences, "done": r.done,
        "interrupted": r.interrupted, "seconds": round(r.seconds, 1),
        "children": r.children, "classes": {c: vars(s) for c, s in r.stats.items()},
        "illegal_ok_examples": r.illegal_ok_examples,
        "findings": [{"kind": f.kind, "class": f.cls, "index": f.index, "call_index": f.call_index,
                      "call": f.call, "detail": f.detail, "file": str(f.file)} for f in r.findings],
    }, indent=1) + "\n")
    return path


def add_arguments(ap: argparse.ArgumentParser) -> None:
    """The options of ``rcci-cosim fuzz``."""
    ap.add_argument("fmu", help="a co-simulation FMU (FMI 2.0)")
    ap.add_argument("--map", help="connection map (TOML): names the engine-speed parameter N_e, whose cycle "
                                  "(120/N_e s) scales the step sizes; else the default experiment's step")
    ap.add_argument("--sequences", type=int, default=2000, help="number of call sequences (default 2000)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the sequences (default 0)")
    ap.add_argument("--timeout", type=float, default=30.0,
                    help="seconds one FMI call may take before it counts as a hang (default 30; 0 = none)")
    ap.add_argument("--out", help="folder for failing sequences and fuzz.json (default results/fuzz/<FMU>)")
    ap.add_argument("--replay", metavar="FILE", help="run one saved sequence and print every call")


def command(args) -> int:
    """``rcci-cosim fuzz``: exit 0 no finding, 1 a crash, hang or non-finite output, 2 unusable input."""
    from cosim.fmi.fmu_io import FMUError
    from cosim.loop.scenario import ScenarioError, load_map

    try:
        read_fmi2(args.fmu)
        cmap = load_map(args.map) if args.map else None
    except (FMUError, ScenarioError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.sequences < 1 or not (args.timeout >= 0 and math.isfinite(args.timeout)):
        print(f"error: --sequences must be >= 1 and --timeout >= 0 (got {args.sequences}, {args.timeout})",
              file=sys.stderr)
        return 2
    if args.replay:
        if not Path(args.replay).is_file():
            print(f"error: {args.replay}: no such file", file=sys.stderr)
            return 2
        return 1 if replay(args.fmu, args.replay, args.timeout) != "done" else 0
    out = Path(args.out) if args.out else Path("results") / "fuzz" / Path(args.fmu).stem
    bar = _progress_bar(f"fuzz {Path(args.fmu).name}")
    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        r = fuzz(args.fmu, sequences=args.sequences, seed=args.seed, timeout=args.timeout, out_dir=out, cmap=cmap,
                 progress=bar)
    finally:
        signal.signal(signal.SIGTERM, previous)
    bar(None, None)
    print(format_report(r))
    print(f"summary:  {out / 'fuzz.json'}")
    return 1 if r.failed else (130 if r.interrupted else 0)


def _interrupt(signum, frame):
    raise KeyboardInterrupt


def _progress_bar(label: str, stream=None):
    """A progress callback (done, total) for a terminal; (None, None) ends the line."""
    stream = stream or sys.stdout
    shown = [False]
    tty = hasattr(stream, "isatty") and stream.isatty()

    def update(done, total):
        if not tty:
            return
        if done is None:
            if shown[0]:
                stream.write("\n")
            return
        stream.write(f"\r{label}: {done}/{total} sequences")
        stream.flush()
        shown[0] = True

    return update


if __name__ == "__main__":
    _ap = argparse.ArgumentParser(description="cosim.tools.fuzz worker (internal; use rcci-cosim fuzz)")
    _ap.add_argument("--worker", required=True)
    _ap.add_argument("--fd", type=int, required=True)
    _a = _ap.parse_args()
    worker_main(_a.worker, _a.fd)
