"""A C test FMU with a configurable fault, for the fault-isolation tests and the fuzzer.

``build_fault_fmu(out_dir, fault="segfault", cycle=30)`` builds (with
:mod:`tests.cfmu`) a controller FMU that fulfils the controller contract
(inputs ``CA50``, ``IMEP``, ``CA50_ref``, ``IMEP_ref``; outputs ``SOI``,
``FQ``, constant commands ``SOI_cmd``/``FQ_cmd`` clipped to
``SOI_min..SOI_max``/``FQ_min..FQ_max``) and so can replace our controller in
``rcci-cosim run``. ``role="plant"`` builds an engine variant instead (inputs
``SOI``, ``FQ``; outputs ``CA50 = 20 - 0.3 SOI`` [CAD], ``IMEP = 32 FQ`` [kPa];
parameter ``N_e``).

Two Integer parameters choose the fault (their start values are the build's
arguments, ``--set controller.fault=N`` changes them for one run):

``fault``
    0 none, 1 segfault (a write through a null pointer in ``fmi2DoStep``),
    2 hang (``fmi2DoStep`` sleeps forever), 3 ``fmi2DoStep`` returns
    ``fmi2Error`` (logging why), 4 it returns ``fmi2Fatal``, 5 NaN on the
    first output (``SOI`` or ``CA50``) from the end of that ``fmi2DoStep`` on.
``fault_cycle``
    the 1-based number of the ``fmi2DoStep`` call that faults; with one step
    per engine cycle, the cycle.
"""
from __future__ import annotations

from pathlib import Path

from cfmu import Var, build_fmu

#: fault name -> value of the ``fault`` parameter
FAULTS = {"none": 0, "segfault": 1, "hang": 2, "error": 3, "fatal": 4, "nan": 5}

#: the units the variables use (declared, so that ``fmpy validate`` finds 0 problems)
UNITS = {"CAD": None, "kPa": {"kg": 1, "m": -1, "s": -2, "factor": 1000.0}, "mg": {"kg": 1, "factor": 1e-6},
         "rpm": {"s": -1, "factor": 0.10471975511965977}}

#: C body of fmi2DoStep (``v[n]`` = variable of value reference n; the step counter lives in ``v[COUNT]``)
_STEP = r"""
    int n = (int)(v[COUNT] += 1.0);
    int fault = (int)v[FAULT];
    %(update)s
    if (n != (int)v[FAULT_CYCLE] && !(fault == 5 && n > (int)v[FAULT_CYCLE])) return 0;
    if (fault == 1) { volatile double *p = (volatile double *)0; *p = 1.0; }
    if (fault == 2) { unsigned int sleep(unsigned int); for (;;) sleep(1); }
    if (fault == 3) { char text[80]; snprintf(text, sizeof text, "fault FMU: fmi2Error in doStep %%d", n);
                      log_error(inst, text); return 3; }
    if (fault == 4) return 4;
    if (fault == 5) v[0 + FIRST_OUTPUT] = NAN;
    return 0;
"""


def _controller():
    variables = [Var("CA50", "input", unit="CAD"), Var("IMEP", "input", unit="kPa"),
                 Var("CA50_ref", "input", unit="CAD"), Var("IMEP_ref", "input", unit="kPa"),
                 Var("SOI", "output", start=40.0, unit="CAD"), Var("FQ", "output", start=19.0, unit="mg"),
                 Var("SOI_cmd", "parameter", start=40.0, unit="CAD"), Var("FQ_cmd", "parameter", start=19.0, unit="mg"),
                 Var("SOI_min", "parameter", start=20.0, unit="CAD"), Var("SOI_max", "parameter", start=60.0, unit="CAD"),
                 Var("FQ_min", "parameter", start=15.0, unit="mg"), Var("FQ_max", "parameter", start=24.0, unit="mg")]
    clip = ("v[4] = fmin(fmax(v[6], v[8]), v[9]); v[5] = fmin(fmax(v[7], v[10]), v[11]);")
    return variables, clip, 4


def _plant():
    variables = [Var("SOI", "input", start=40.0, unit="CAD"), Var("FQ", "input", start=19.0, unit="mg"),
                 Var("CA50", "output", start=8.0, unit="CAD"), Var("IMEP", "output", start=608.0, unit="kPa"),
                 Var("N_e", "parameter", start=1000.0, unit="rpm")]
    return variables, "v[2] = 20.0 - 0.3 * v[0]; v[3] = 32.0 * v[1];", 2


def build_fault_fmu(out_dir, fault: str = "none", cycle: int = 30, *, role: str = "controller",
                    name: str | None = None, fmi_version: str = "2.0") -> Path:
    """Build ``out_dir/<name>.fmu`` (default name FaultController / FaultPlant; FMI 2.0 or 3.0)
    faulting as ``fault`` at ``cycle``."""
    if fault not in FAULTS:
        raise ValueError(f"fault {fault!r}: one of {', '.join(FAULTS)}")
    variables, update, first_output = {"controller": _controller, "plant": _plant}[role]()
    variables = variables + [Var("fault", "parameter", "Integer", FAULTS[fault]),
                             Var("fault_cycle", "parameter", "Integer", int(cycle))]
    n = len(variables)
    defines = (f"enum {{ FAULT = {n - 2}, FAULT_CYCLE = {n - 1}, COUNT = {n}, FIRST_OUTPUT = {first_output} }};")
    step = defines + (_STEP % {"update": update})
    return build_fmu(Path(out_dir), name or f"Fault{role.capitalize()}", variables, init=update, step=step,
                     extra_slots=1, units=UNITS, fmi_version=fmi_version)
