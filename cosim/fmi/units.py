"""Units by meaning: compare and convert an FMU variable's unit to a contract unit.

A unit is its SI base-unit exponents (kg, m, s, A, K, mol, cd, rad, as FMI
2.0/3.0 ``BaseUnit`` writes them) plus ``factor`` and ``offset``:
``value in SI = factor * value + offset``. An FMU's unit is read from its
``UnitDefinitions`` when the unit has a ``BaseUnit`` there; otherwise (no
definition, or a definition without ``BaseUnit``, as pythonfmu writes) from
:data:`COMMON` below. Two units are compatible when their exponents agree;
the conversion ``contract = scale * fmu + offset`` then follows from both
factors and offsets (:func:`conversion`).

:func:`link_conversion` is THE unit check: :func:`cosim.loop.contract.interface_problems`
reports its error and the master's run plan applies the conversion it returns.
An explicit ``scale``/``offset`` in the connection map overrides it (no unit
check: the map's author knows). The map may declare the unit of a variable
the FMU leaves blank (``unit = "bar"``): it is then converted by meaning like
a declared one. A variable without a unit that the map does not declare is
taken in the contract's unit (``by = "assumed"``: the master warns, run
``--strict`` refuses it). A unit string that neither the FMU defines nor
:data:`COMMON` knows only matches the same string.

Common engine units used for undefined units (angles in ``rad`` exponents,
``deg`` = pi/180 rad; revolutions per minute as 1/60 s^-1). Crank-angle
units with a reference (``deg bTDC``, ``deg aTDC``) are deliberately not in
the table: SOI counts before and CA50 after top dead centre, and a wrong
sign is worse than an error that asks for the map's scale::

    angle        CAD, deg, degCA, deg CA, °        (crank angle degree = deg)
                 rad
    pressure     Pa, hPa, kPa, bar, mbar, MPa, psi
    mass         mg, g, kg; mg/cycle, mg/cyc, mg/stroke (fuel per cycle: as mg)
    speed        rpm, 1/min, rev/min, min-1; 1/s, Hz
    temperature  K, degC, °C (offset 273.15), degF
    time         s, ms, us
    ratio        1, % (0.01), - (dimensionless)
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Dict, Mapping, Optional, Tuple

EXPONENTS = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")


@dataclass(frozen=True)
class UnitDef:
    """``SI value = factor * value + offset``, SI unit = product of base units ** exponents."""

    name: str
    exponents: Tuple[int, ...]
    factor: float = 1.0
    offset: float = 0.0

    def dimension(self) -> str:
        """Human-readable SI dimension, e.g. 'kg m^-1 s^-2' ('1' if dimensionless)."""
        parts = [b if e == 1 else f"{b}^{e}" for b, e in zip(EXPONENTS, self.exponents) if e]
        return " ".join(parts) or "1"


def _u(name: str, factor: float = 1.0, offset: float = 0.0, **exp: int) -> UnitDef:
    return UnitDef(name, tuple(int(exp.get(b, 0)) for b in EXPONENTS), factor, offset)


_DEG = math.pi / 180.0
_PA = dict(kg=1, m=-1, s=-2)
#: undefined units the master recognises (see the module docstring)
COMMON: Dict[str, UnitDef] = {u.name: u for u in (
    _u("CAD", _DEG, rad=1), _u("deg", _DEG, rad=1), _u("degCA", _DEG, rad=1), _u("deg CA", _DEG, rad=1),
    _u("°", _DEG, rad=1), _u("rad", rad=1),
    _u("Pa", **_PA), _u("hPa", 1e2, **_PA), _u("kPa", 1e3, **_PA), _u("bar", 1e5, **_PA),
    _u("mbar", 1e2, **_PA), _u("MPa", 1e6, **_PA),
    _u("psi", 6894.757293168, **_PA),
    _u("mg", 1e-6, kg=1), _u("g", 1e-3, kg=1), _u("kg", kg=1),
    _u("mg/cycle", 1e-6, kg=1), _u("mg/cyc", 1e-6, kg=1), _u("mg/stroke", 1e-6, kg=1),
    _u("rpm", 1 / 60, s=-1), _u("1/min", 1 / 60, s=-1), _u("rev/min", 1 / 60, s=-1), _u("min-1", 1 / 60, s=-1),
    _u("1/s", s=-1), _u("Hz", s=-1),
    _u("K", K=1), _u("degC", 1.0, 273.15, K=1), _u("°C", 1.0, 273.15, K=1), _u("degF", 5 / 9, 273.15 - 32 * 5 / 9, K=1),
    _u("s", s=1), _u("ms", 1e-3, s=1), _u("us", 1e-6, s=1),
    _u("1"), _u("-"), _u("%", 0.01),
)}


class UnitError(ValueError):
    """An FMU unit that cannot be converted to the contract's unit; the message says what to write."""


def fmu_unit(model_description, variable) -> Optional[UnitDef | str]:
    """The unit of ``variable``: a :class:`UnitDef`, the bare unit string if unknown, None if it has none."""
    name = getattr(variable, "unit", None)
    declared = getattr(variable, "declaredType", None)
    if not name and declared is not None:
        name = getattr(declared, "unit", None)
    return unit_named(model_description, name) if name else None


def unit_named(model_description, name: str) -> UnitDef | str:
    """The unit ``name`` as the FMU's ``UnitDefinitions`` (with a ``BaseUnit``) or :data:`COMMON` define it,
    else the bare string."""
    for unit in getattr(model_description, "unitDefinitions", None) or ():
        if unit.name == name and unit.baseUnit is not None:
            b = unit.baseUnit
            return UnitDef(name, tuple(int(getattr(b, e) or 0) for e in EXPONENTS),
                           float(b.factor if b.factor is not None else 1.0),
                           float(b.offset if b.offset is not None else 0.0))
    return COMMON.get(name, name)


def conversion(source: UnitDef, target: UnitDef) -> Optional[Tuple[float, float]]:
    """``(scale, offset)`` with ``target value = scale * source value + offset``, None if incompatible."""
    if source.exponents != target.exponents:
        return None
    scale = source.factor / target.factor
    offset = (source.offset - target.offset) / target.factor
    return scale, offset


@dataclass(frozen=True)
class Conversion:
    """How one mapped variable is converted: ``contract = scale * fmu + offset``."""

    scale: float
    offset: float
    source: str  # 'identity' | 'units' | 'map' | 'assumed' (no unit: taken in the contract's)
    fmu_unit: Optional[str] = None
    contract_unit: Optional[str] = None

    def record(self) -> dict:
        """JSON-ready description for the run metadata."""
        return {"fmu_unit": self.fmu_unit, "contract_unit": self.contract_unit, "scale": self.scale,
                "offset": self.offset, "by": self.source}


def _clean(x: float) -> float:
    """Round-off of the factor arithmetic away (pi/180 / pi/180 -> exactly 1)."""
    r = round(x, 12)
    return r if abs(r - x) <= 1e-12 * max(1.0, abs(x)) else x


def link_conversion(model_description, variable, contract_unit: Optional[str], port: str,
                    explicit: Optional[Tuple[float, float]] = None, map_unit: Optional[str] = None) -> Conversion:
    """THE unit check of one port: the conversion of ``variable`` to ``contract_unit``.

    ``explicit`` is the map's ``(scale, offset)`` if the map gives one (it wins,
    unchecked); ``map_unit`` the unit the map declares for a variable the FMU
    leaves without one. A variable without a unit either way is taken in
    ``contract_unit`` (source ``assumed``). Raises :class:`UnitError` for an
    incompatible or unknown unit, or a map unit other than the FMU's, naming
    the port, both units and the line to write into the map.
    """
    unit = fmu_unit(model_description, variable)
    unit_name = unit.name if isinstance(unit, UnitDef) else unit
    if explicit is not None:
        return Conversion(float(explicit[0]), float(explicit[1]), "map", unit_name or map_unit, contract_unit)
    if map_unit is not None:
        if unit is not None and unit_name != map_unit:
            raise UnitError(f"the map declares unit {map_unit!r} for {variable.name!r}, the FMU declares "
                            f"{unit_name!r}: leave the map's unit out (the FMU's is converted by meaning)")
        unit, unit_name = unit_named(model_description, map_unit), map_unit
    if unit is None and contract_unit is not None:
        return Conversion(1.0, 0.0, "assumed", None, contract_unit)
    if unit is None or contract_unit is None or unit_name == contract_unit:
        return Conversion(1.0, 0.0, "identity", unit_name, contract_unit)
    target = COMMON[contract_unit]
    fix = (f'write the conversion into the map, {port} = {{ name = "{variable.name}", scale = ..., offset = ... }} '
           f'with {port} [{contract_unit}] = scale * {variable.name} [{unit_name}] + offset')
    if not isinstance(unit, UnitDef):
        raise UnitError(f"unit {unit_name!r} is unknown (not in the FMU's UnitDefinitions with a BaseUnit, not a "
                        f"common unit), expected {contract_unit!r}: {fix}")
    found = conversion(unit, target)
    if found is None:
        raise UnitError(f"unit {unit_name!r} ({unit.dimension()}) is not compatible with {contract_unit!r} "
                        f"({target.dimension()}): map a variable in a {contract_unit}-compatible unit, or {fix}")
    scale, offset = _clean(found[0]), _clean(found[1])
    return Conversion(scale, offset, "identity" if (scale, offset) == (1.0, 0.0) else "units",
                      unit_name, contract_unit)


def describe(conversions: Mapping[str, Conversion]) -> Dict[str, dict]:
    """The non-trivial conversions of a side, JSON-ready (for the run metadata)."""
    return {k: c.record() for k, c in conversions.items() if c.source != "identity"}


_UNDEFINED = re.compile(r'The unit "(?P<unit>[^"]+)" of variable "[^"]+" \(line \d+\) is not defined')


def undefined_common_unit(fmpy_problem: str) -> Optional[str]:
    """The unit of an fmpy validation problem "The unit X of variable Y is not defined" if X is in
    :data:`COMMON` (the master reads it by meaning: a note, not a problem), else None."""
    found = _UNDEFINED.search(fmpy_problem)
    return found.group("unit") if found and found.group("unit") in COMMON else None
