"""Interface contracts of an engine FMU and a controller FMU (FMI level only).

A third-party FMU fulfils a contract if it has these variables with this
causality, type and unit. Names may be mapped later by the master; this module
checks a model description as it is.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, List, Optional, Tuple


@dataclass(frozen=True)
class Port:
    name: str
    causality: str  # input | output | parameter
    type: str = "Real"
    unit: Optional[str] = None


def _ports(causality: str, spec: Tuple) -> Tuple[Port, ...]:
    return tuple(Port(name, causality, *rest) for name, *rest in spec)


PLANT = _ports("input", (("SOI", "Real", "CAD"), ("FQ", "Real", "mg"))) + _ports("output", (
    ("CA50", "Real", "CAD"), ("IMEP", "Real", "kPa"), ("T_soc", "Real", "K"), ("P_soc", "Real", "kPa"),
    ("SOC", "Real", "CAD"), ("misfire", "Boolean"), ("cycle", "Integer"),
)) + _ports("parameter", (
    ("PR", "Real", "%"), ("T_in", "Real", "K"), ("P_in", "Real", "kPa"), ("N_e", "Real", "rpm"),
    ("cv_CA50", "Real", "CAD"), ("cv_IMEP", "Real", "kPa"), ("noise_CA50", "Real", "CAD"),
    ("noise_IMEP", "Real", "kPa"), ("seed", "Integer"),
))

CONTROLLER = _ports("input", (
    ("CA50", "Real", "CAD"), ("IMEP", "Real", "kPa"), ("CA50_ref", "Real", "CAD"), ("IMEP_ref", "Real", "kPa"),
)) + _ports("output", (
    ("SOI", "Real", "CAD"), ("FQ", "Real", "mg"), ("CA50_adm", "Real", "CAD"), ("IMEP_adm", "Real", "kPa"),
    ("T_soc_est", "Real", "K"), ("P_soc_est", "Real", "kPa"), ("status", "Integer"), ("solve_time", "Real", "s"),
)) + _ports("parameter", (
    ("N", "Integer"), ("beta_CA50", "Real"), ("beta_IMEP", "Real"),
    ("SOI_min", "Real", "CAD"), ("SOI_max", "Real", "CAD"), ("FQ_min", "Real", "mg"), ("FQ_max", "Real", "mg"),
    ("CA50_min", "Real", "CAD"), ("CA50_max", "Real", "CAD"), ("IMEP_min", "Real", "kPa"),
    ("IMEP_max", "Real", "kPa"), ("lambda", "Real"), ("objective", "String"), ("solver", "String"),
    ("offset_free", "Boolean"), ("N_e", "Real", "rpm"),
))

CONTRACTS: Dict[str, Tuple[Port, ...]] = {"plant": PLANT, "controller": CONTROLLER}


def guess_contract(model_description) -> str:
    """'plant' or 'controller', whichever the FMU's inputs resemble more."""
    names = {v.name for v in model_description.modelVariables if v.causality == "input"}
    score = {k: len(names & {p.name for p in ports if p.causality == "input"}) for k, ports in CONTRACTS.items()}
    return max(score, key=score.get)


def check(model_description, contract: str) -> List[str]:
    """Mismatches between the FMU's variables and the contract (empty = fulfilled)."""
    variables = {v.name: v for v in model_description.modelVariables}
    problems = []
    for port in CONTRACTS[contract]:
        v = variables.get(port.name)
        if v is None:
            problems.append(f"missing {port.causality} {port.name!r} ({port.type}{', ' + port.unit if port.unit else ''})")
            continue
        if v.causality != port.causality:
            problems.append(f"{port.name}: causality {v.causality!r}, expected {port.causality!r}")
        if v.type != port.type:
            problems.append(f"{port.name}: type {v.type}, expected {port.type}")
        unit = v.unit or (v.declaredType.unit if v.declaredType is not None else None)
        if port.unit is not None and unit != port.unit:
            problems.append(f"{port.name}: unit {unit!r}, expected {port.unit!r}")
    return problems
