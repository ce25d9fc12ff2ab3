"""The controller's status bits (:class:`Status`); their meanings are the table of
:mod:`fmu_controller.controller` ("Status codes")."""
from __future__ import annotations

from enum import IntFlag
from types import SimpleNamespace

__all__ = ["Status"]


class Status(IntFlag):
    """Controller status bits (see :mod:`fmu_controller.controller`, "Status codes", for the table)."""

    OK = 0
    MEAS_REJECTED = 1
    REF_REJECTED = 2
    FALLBACK_SHIFTED = 4
    FALLBACK_DSMC = 8
    SATURATED = 16
    ESTIMATE_RESET = 32
    INTERNAL_ERROR = 64


#: the Status bits as plain ints for step()'s bookkeeping (on Python 3.11 reading an IntFlag member or
#: combining two costs several times a plain int's operation)
BIT = SimpleNamespace(**{name: int(flag) for name, flag in Status.__members__.items()})
