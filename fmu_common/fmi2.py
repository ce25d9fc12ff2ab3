"""FMI 2.0 co-simulation rules that an FMU and a master both apply (no dependencies).

States of the calling sequence (FMI 2.0 section 4.2.4, "State Machine of
Calling Sequence from Master to Slave") and the conditions of its table on
fmi2SetXXX: who may be set in which state.
"""
from __future__ import annotations

from typing import Optional

INSTANTIATED = "instantiated"
INITIALIZATION = "initializationMode"
STEP_COMPLETE = "stepComplete"
STEP_FAILED = "stepFailed"
TERMINATED = "terminated"
ERROR = "error"
FATAL = "fatal"

#: relative tolerance (floor 1 s) on "currentCommunicationPoint is the FMU's current time"
#: (fmi2DoStep, FMI 2.0 section 4.2.2): covers t0 + k*h against an accumulated t + h
TIME_TOLERANCE = 1e-9


def default_initial(causality: str, variability: str) -> str:
    """``initial`` of a variable that does not declare it (FMI 2.0 section 2.2.7; "" for inputs)."""
    if causality == "parameter" or variability == "constant":
        return "exact"
    if causality == "input":
        return ""
    return "calculated"


def may_set(causality: str, variability: str, initial: Optional[str], state: str) -> bool:
    """May fmi2SetXXX set a variable of these attributes in ``state``? (FMI 2.0 section 4.2.4, table)."""
    causality, variability = causality or "local", variability or "continuous"
    if variability == "constant" or causality == "independent":
        return False
    initial = initial or default_initial(causality, variability)
    if state == INSTANTIATED:
        return causality == "input" or initial in ("exact", "approx")
    if state == INITIALIZATION:
        return causality == "input" or initial == "exact"
    if state == STEP_COMPLETE:
        return causality == "input" or (causality == "parameter" and variability == "tunable")
    return False


def same_time(t: float, expected: float) -> bool:
    """Is communication point ``t`` [s] the time ``expected`` [s] (within :data:`TIME_TOLERANCE`)?"""
    return abs(t - expected) <= TIME_TOLERANCE * max(1.0, abs(t), abs(expected))
