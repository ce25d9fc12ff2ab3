"""The RCCIEngine FMU's variables: one table for the pythonfmu FMU and the native one.

Value references are the positions in :data:`VARIABLES` (the native C code uses
the same numbers through its generated ``config.h``). Start values of inputs and
parameters are the engine's defaults (:mod:`fmu_plant.engine`); outputs other
than ``cycle`` start at the steady operating point there (:func:`start_values`).
"""
from __future__ import annotations

from typing import Dict

from fmu_common.variables import Variable
from fmu_plant.engine import FQ0, SOI0, OperatingConditions, RCCIEngineModel, Variability, cycle_period

MODEL_NAME = "RCCIEngine"
DESCRIPTION = "Physics-based cycle-by-cycle RCCI engine model (CA50, IMEP, T_soc, P_soc from SOI, FQ)"
AUTHOR = "rcci-cosim"
VERSION = "0.1.0"
#: input names the outputs depend on during initialization (none while stepping)
INITIAL_DEPENDENCIES = ("SOI", "FQ")

_C, _V = OperatingConditions(), Variability()

VARIABLES = (
    Variable("SOI", "Real", "input", "start of injection of the direct-injected fuel [CAD bTDC]", "CAD", SOI0),
    Variable("FQ", "Real", "input", "total injected fuel quantity per cycle [mg/cycle]", "mg", FQ0),
    Variable("CA50", "Real", "output", "crank angle of 50 % mass fraction burned (measured) [CAD aTDC]", "CAD"),
    Variable("IMEP", "Real", "output", "indicated mean effective pressure (measured) [kPa]", "kPa"),
    Variable("T_soc", "Real", "output", "in-cylinder temperature at start of combustion [K]", "K"),
    Variable("P_soc", "Real", "output", "in-cylinder pressure at start of combustion [kPa]", "kPa"),
    Variable("SOC", "Real", "output", "start of combustion [CAD aTDC]", "CAD"),
    Variable("misfire", "Boolean", "output", "true if the last completed cycle misfired or burned partially"),
    Variable("cycle", "Integer", "output", "number of completed engine cycles", start=0, initial_exact=True),
    Variable("PR", "Real", "parameter", "premixed ratio: port-injected (iso-octane) share of the fuel mass [%]",
             "%", _C.PR),
    Variable("T_in", "Real", "parameter", "intake manifold temperature [K]", "K", _C.T_in),
    Variable("P_in", "Real", "parameter", "intake manifold pressure [kPa]", "kPa", _C.P_in),
    Variable("N_e", "Real", "parameter", "engine speed [rpm]; one cycle lasts 120/N_e s", "rpm", _C.N_e),
    Variable("cv_CA50", "Real", "parameter",
             "cyclic variability: open-loop std. dev. of CA50 at the operating point [CAD]", "CAD", _V.cv_CA50),
    Variable("cv_IMEP", "Real", "parameter",
             "cyclic variability: open-loop std. dev. of IMEP at the operating point [kPa]", "kPa", _V.cv_IMEP),
    Variable("noise_CA50", "Real", "parameter", "measurement noise std. dev. added to CA50 [CAD]", "CAD",
             _V.noise_CA50),
    Variable("noise_IMEP", "Real", "parameter", "measurement noise std. dev. added to IMEP [kPa]", "kPa",
             _V.noise_IMEP),
    Variable("seed", "Integer", "parameter", "seed of cyclic variability and measurement noise", start=_V.seed),
)

#: the cycle outputs published from a CycleResult (Real outputs, same names as its fields)
CYCLE_OUTPUTS = tuple(v.name for v in VARIABLES if v.causality == "output" and v.type == "Real")


def default_experiment() -> Dict[str, float]:
    """100 cycles, one cycle per step, at the default engine speed [s]."""
    period = cycle_period(_C.N_e)
    return {"start_time": 0.0, "stop_time": 100 * period, "step_size": period}


def start_values() -> Dict[str, object]:
    """name -> start value; outputs at the default parameters' steady operating point."""
    result = RCCIEngineModel(_C, _V).reset(SOI0, FQ0)
    starts = {v.name: v.start for v in VARIABLES}
    starts.update({name: float(getattr(result, name)) for name in CYCLE_OUTPUTS})
    starts["misfire"] = bool(result.misfire)
    return starts
