"""Variable tables of our FMUs: one source for the pythonfmu adapters and the native (C) FMUs.

A table is a tuple of :class:`Variable`. The pythonfmu adapter registers its
variables from it (:func:`pythonfmu_variable`); the native build writes the
FMI 2.0 and FMI 3.0 modelDescription.xml, the C ``config.h`` (value-reference
constants) and ``variables.c`` (the C table of fmu_common/native/fmu_model.h)
from it (:mod:`fmu_common.native_description`). Value references are the
positions in the table.

Roles (the FMI attributes every FMU of ours gives a causality):

* ``input``: no variability or initial written (continuous; FMI default);
* ``output``: ``variability="discrete"`` (outputs change only at cycle ends),
  ``initial="approx"`` (recomputed at initialization) unless the table says
  ``initial="exact"`` (e.g. a cycle counter);
* ``parameter``: ``variability="fixed"`` (set before initialization), initial exact;
  a parameter with ``constant=True`` is fixed when the FMU is built (a native controller's design):
  written ``causality="local" variability="constant"`` with its value, never settable.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Dict, Optional, Sequence

#: FMI unit definitions (SI base-unit exponents and factor) of every unit our FMUs use. CAD = crank-angle degree.
UNIT_DEFINITIONS: Dict[str, Dict[str, float]] = {
    "CAD": {"rad": 1, "factor": math.pi / 180.0},
    "kPa": {"kg": 1, "m": -1, "s": -2, "factor": 1000.0},
    "K": {"K": 1},
    "mg": {"kg": 1, "factor": 1e-6},
    "rpm": {"rad": 1, "s": -1, "factor": 2.0 * math.pi / 60.0},
    "%": {"factor": 0.01},
    "s": {"s": 1},
}

TYPES = ("Real", "Integer", "Boolean", "String")
CAUSALITIES = ("input", "output", "parameter")


@dataclass(frozen=True)
class Variable:
    """One scalar variable of an FMU's table."""

    name: str
    type: str  # Real, Integer, Boolean, String (FMI 3.0: Float64, Int32, Boolean, String)
    causality: str  # input, output, parameter
    description: str
    unit: Optional[str] = None  # a key of UNIT_DEFINITIONS
    start: Optional[float] = None  # None: the model computes it (an output's steady operating point)
    initial_exact: bool = False  # an output that starts exactly at ``start`` (not recomputed)
    constant: bool = False  # a parameter fixed when the FMU is built (see the module docstring)

    def __post_init__(self):
        if self.type not in TYPES or self.causality not in CAUSALITIES:
            raise ValueError(f"{self.name}: type {self.type!r} / causality {self.causality!r} unknown")
        if self.unit is not None and self.unit not in UNIT_DEFINITIONS:
            raise KeyError(f"unit {self.unit!r} of {self.name} has no definition")
        if self.constant and self.causality != "parameter":
            raise ValueError(f"{self.name}: only a parameter can be fixed at build (constant), not an {self.causality}")

    @property
    def fmi_causality(self) -> str:
        """FMI causality as written: a parameter fixed at build is a local constant."""
        return "local" if self.constant else self.causality

    @property
    def variability(self) -> Optional[str]:
        """FMI variability as written (None: not written, continuous)."""
        if self.constant:
            return "constant"
        return {"input": None, "output": "discrete", "parameter": "fixed"}[self.causality]

    @property
    def initial(self) -> Optional[str]:
        """FMI initial as written (None: not written; a parameter's default is exact)."""
        if self.causality != "output":
            return None
        return "exact" if self.initial_exact else "approx"


def by_name(table: Sequence[Variable]) -> Dict[str, Variable]:
    return {v.name: v for v in table}


def value_references(table: Sequence[Variable]) -> Dict[str, int]:
    """name -> value reference (its position in the table)."""
    return {v.name: i for i, v in enumerate(table)}


def pythonfmu_variable(v: Variable):
    """The pythonfmu variable (Real, Integer, Boolean) of ``v`` with its role's FMI attributes."""
    import pythonfmu
    from pythonfmu.enums import Fmi2Causality, Fmi2Initial, Fmi2Variability

    kwargs = {"causality": Fmi2Causality[v.causality], "description": v.description}
    if v.variability is not None:
        kwargs["variability"] = Fmi2Variability[v.variability]
    if v.initial is not None:
        kwargs["initial"] = Fmi2Initial[v.initial]
    return getattr(pythonfmu, v.type)(v.name, **kwargs)
