"""Seeded random FMI 2.0 call sequences, one generator per class (see the package doc)."""
from __future__ import annotations

import math
import random
from typing import List, Optional

from cosim.tools.fuzz.machine import INIT, INSTANTIATED, STEP_COMPLETE, TYPES, Target, _is_number, _kind, settable

CLASSES = ("lifecycle", "steps", "order", "refs", "state")

REAL_SPECIAL = [math.nan, math.inf, -math.inf, 1.7976931348623157e308, -1.7976931348623157e308, 1e300, -1e300,
                1e-300, 2.2250738585072014e-308, 5e-324, -5e-324, 0.0, -0.0, 1e15, -1e15]
INT_SPECIAL = [0, -1, 1, 2 ** 31 - 1, -2 ** 31, 10 ** 6, -10 ** 6]
STR_SPECIAL = ["", " ", "x" * 5000, "\u00fc\u00df\u20ac", "None", "nan", "0", "qp", "socp"]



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
