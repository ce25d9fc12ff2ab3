"""Where a process that steps FMUs is: which FMU, which FMI call, which cycle.

A process publishes this in a :class:`Heartbeat`, a small C struct. In a
supervised worker (:mod:`cosim.runtime.isolation`) the struct lives in memory shared
with the supervising parent, which reads it when the worker dies or stops
answering: no per-call message crosses a pipe. Elsewhere it is a private struct
and costs the same few stores.

Writers (:class:`cosim.fmi.fmu_io.FMUInstance`, around every FMI call, and the
master, per cycle): before a call ``where = code(role, call)`` and
``seq += 1`` (odd: inside the call); after it ``seq += 1`` (even). ``cycle``
is the master step in progress (0: initialization), ``done`` the last cycle
whose row is written, ``job`` the number of the job running (0: idle).

The one field the supervisor writes is ``stop``: set, it asks the master to
end the run at the next cycle boundary as if Ctrl-C had been pressed there
(outside every FMU call: an exception raised inside a pythonfmu FMU's Python,
as a signal handler would, makes it return fmi2Fatal and corrupts the heap).
"""
from __future__ import annotations

import ctypes
from typing import Tuple

#: roles an FMU instance can have in a job (its instance name); 0 is any other
ROLES = ("FMU", "plant", "controller")
_FMI3_TYPES = ("Float32", "Float64", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32", "Int64", "UInt64",
               "Boolean", "String", "Binary", "Clock")
#: FMI 2.0 and 3.0 calls, numbered for the heartbeat (0: none yet)
CALLS = ("", "fmi2Instantiate", "fmi2SetupExperiment", "fmi2EnterInitializationMode",
         "fmi2ExitInitializationMode", "fmi2DoStep", "fmi2GetReal", "fmi2GetInteger", "fmi2GetBoolean",
         "fmi2GetString", "fmi2SetReal", "fmi2SetInteger", "fmi2SetBoolean", "fmi2SetString", "fmi2Terminate",
         "fmi2FreeInstance", "fmi2Reset", "fmi2GetFMUstate", "fmi2SetFMUstate", "fmi2FreeFMUstate",
         "fmi2SerializedFMUstateSize", "fmi2SerializeFMUstate", "fmi2DeSerializeFMUstate", "fmi2CancelStep",
         "fmi3InstantiateCoSimulation", "fmi3EnterInitializationMode", "fmi3ExitInitializationMode",
         "fmi3EnterStepMode", "fmi3EnterEventMode", "fmi3UpdateDiscreteStates", "fmi3DoStep", "fmi3Terminate",
         "fmi3FreeInstance", "fmi3Reset", "fmi3GetFMUState", "fmi3SetFMUState", "fmi3FreeFMUState",
         "fmi3SerializedFMUStateSize", "fmi3SerializeFMUState", "fmi3DeserializeFMUState")
CALLS += tuple(f"fmi3{op}{t}" for t in _FMI3_TYPES for op in ("Get", "Set"))
_CALL_INDEX = {name: i for i, name in enumerate(CALLS)}
_STRIDE = 128  # code = role * _STRIDE + call index
assert len(CALLS) <= _STRIDE


class Heartbeat(ctypes.Structure):
    _fields_ = [("seq", ctypes.c_uint64), ("where", ctypes.c_int64), ("cycle", ctypes.c_int64),
                ("done", ctypes.c_int64), ("job", ctypes.c_int64), ("stop", ctypes.c_int64)]


SIZE = ctypes.sizeof(Heartbeat)
#: positions of the fields in :func:`words`
SEQ, WHERE, CYCLE, DONE, JOB, STOP = range(len(Heartbeat._fields_))


def words(beat: Heartbeat) -> memoryview:
    """The fields of ``beat`` as one memoryview of signed 64-bit integers, indexed by :data:`SEQ` ..
    :data:`STOP`: the same memory, for the per-call stores of a hot loop (an item store costs about half
    a ctypes field store)."""
    return memoryview(beat).cast("B").cast("q")


def code(role: str, call: str) -> int:
    """The ``where`` value of FMI call ``call`` (a name of :data:`CALLS`) of the FMU in ``role``."""
    return (ROLES.index(role) if role in ROLES else 0) * _STRIDE + _CALL_INDEX.get(call, 0)


def decode(where: int) -> Tuple[str, str]:
    """(role, call) of a ``where`` value."""
    role, call = divmod(int(where), _STRIDE)
    return (ROLES[role] if 0 <= role < len(ROLES) else "FMU"), (CALLS[call] if 0 <= call < len(CALLS) else "")


#: this process's heartbeat: private until :func:`install` shares one
current = Heartbeat()


def install(beat: Heartbeat) -> None:
    """Publish through ``beat`` from now on (FMU instances created later write into it)."""
    global current
    current = beat
