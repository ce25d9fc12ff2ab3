"""The child's side: runs sequences on one FMU in this process and reports every call before and after it."""
from __future__ import annotations

import math
import time
from ctypes import byref, c_size_t, create_string_buffer
from pathlib import Path
from typing import List, Sequence

from cosim.runtime.supervisor import Channel
from cosim.tools.fuzz.machine import FATAL, FREED, Machine, Target, read_fmi2


class SequenceRunner:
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


def worker_main(fmu: str) -> None:
    """The child process: run the sequences the parent sends on ``fmu``, reporting every call, until its
    input ends (the messages travel as :class:`cosim.runtime.supervisor.Channel` carries them)."""
    import faulthandler

    from cosim.fmi.fmu_io import exit_process

    faulthandler.enable()
    channel = Channel()
    runner = SequenceRunner(fmu, channel.send)
    for msg in channel:
        runner.run(msg["calls"])
    channel.close()
    exit_process(0)
