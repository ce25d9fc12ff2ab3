"""Build small non-Python co-simulation FMUs (FMI 2.0 and 3.0) in the test suite.

A test describes its variables and writes two C function bodies; this module
generates the FMI boilerplate around them, compiles it with the system C
compiler against the FMI headers that ship with fmpy and zips the FMU. The
same model can be built as FMI 2.0 and as FMI 3.0, so both versions of one
engine run the same arithmetic.

The model sees one array ``double v[]``: ``v[vr]`` is the variable with value
reference ``vr`` (Integer and Boolean variables are stored as doubles too);
slots from ``len(variables)`` on, ``extra_slots`` of them, are internal state.
``init`` runs at exit-initialization, ``step`` once per doStep with
``t`` (communication point) and ``h`` (step size) and returns an FMI status
(0 OK, 1 warning, 2 discard, 3 error, 4 fatal; the same numbers in FMI 2.0
and 3.0). Bodies are C statements; ``log_error(inst, "text")`` is available.

Example::

    fmu = build_fmu(tmp_path, "Gain", [Var("u", "input", start=1.0),
                                       Var("y", "output", start=2.0, unit="bar")],
                    init="v[1] = 2 * v[0];", step="v[1] = 2 * v[0]; return 0;")

``binaries`` names the platforms to ship: ``"native"`` (this machine's,
compiled), or any other platform folder name, which gets a file that is not a
loadable library (a stand-in for a vendor's Windows-only FMU, say).
``sources=True`` ships the generated C file under ``sources/`` (FMI 2.0:
listed in ``<SourceFiles>``; FMI 3.0: in ``sources/buildDescription.xml``).
"""
from __future__ import annotations

import platform
import shutil
import subprocess
import uuid
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import List, Mapping, Optional, Sequence
from xml.sax.saxutils import quoteattr

import fmpy

HEADERS = Path(fmpy.__file__).parent / "c-code"


@dataclass(frozen=True)
class Var:
    """One scalar variable; ``type`` is "Real", "Integer" or "Boolean" (FMI 3.0: Float64, Int32, Boolean)."""

    name: str
    causality: str  # parameter, input, output, local
    type: str = "Real"
    start: float = 0.0
    unit: Optional[str] = None
    variability: Optional[str] = None  # default: tunable for parameters, discrete for Integer/Boolean, else continuous


def compiler() -> Optional[str]:
    """The C compiler to use, or None."""
    return shutil.which("cc") or shutil.which("gcc")


def compile_host(cc: str, source: Path, exe: Path, extra: Sequence[str] = (), includes: Sequence[Path] = ()) -> Path:
    """A C host program (tests/c_host) compiled against fmpy's FMI headers, without a warning (asserted)."""
    done = subprocess.run([cc, "-std=c99", "-D_POSIX_C_SOURCE=200809L", "-Wall", "-Wextra", "-O2", f"-I{HEADERS}",
                           *(f"-I{i}" for i in includes), "-o", str(exe), str(source), *extra],
                          capture_output=True, text=True)
    assert done.returncode == 0 and not done.stderr.strip(), f"compiling {Path(source).name}:\n{done.stderr}"
    return Path(exe)


def native_platform(fmi_version: str) -> str:
    machine = platform.machine().lower()
    system = platform.system().lower()
    if fmi_version.startswith("2"):
        return {"linux": "linux", "darwin": "darwin", "windows": "win"}[system] + ("64" if "64" in machine else "32")
    arch = {"amd64": "x86_64", "arm64": "aarch64"}.get(machine, machine)
    return f"{arch}-{ {'windows': 'windows', 'darwin': 'darwin'}.get(system, 'linux') }".replace(" ", "")


def _variability(v: Var) -> str:
    if v.variability:
        return v.variability
    if v.causality == "parameter":
        return "tunable" if v.type == "Real" else "fixed"
    return "continuous" if v.type == "Real" else "discrete"


def _literal(v: Var) -> str:
    if v.type == "Boolean":
        return "true" if v.start else "false"
    if v.type == "Integer":
        return str(int(v.start))
    return repr(float(v.start))


def _unit_definitions(units: Optional[Mapping[str, Optional[Mapping[str, float]]]]) -> List[str]:
    if not units:
        return []
    lines = ["  <UnitDefinitions>"]
    for unit, base in units.items():
        if base:
            attrs = " ".join(f'{k}="{v!r}"' for k, v in base.items())
            lines.append(f'    <Unit name={quoteattr(unit)}><BaseUnit {attrs}/></Unit>')
        else:
            lines.append(f'    <Unit name={quoteattr(unit)}/>')
    lines.append("  </UnitDefinitions>")
    return lines


def model_description(fmi_version: str, name: str, variables: Sequence[Var], guid: str, step_size: float,
                      sources: Optional[str] = None,
                      units: Optional[Mapping[str, Optional[Mapping[str, float]]]] = None) -> str:
    """The modelDescription.xml of the FMU (value reference = position in ``variables``; FMI 3.0: + 1).

    ``units``: unit name -> BaseUnit attributes (e.g. ``{"kg": 1, "m": -1, "s": -2, "factor": 1e5}``
    for bar) or None, written as ``<UnitDefinitions>``; without it units stay undefined (which fmpy's
    validation reports, as for many vendor FMUs)."""
    outputs = [i for i, v in enumerate(variables) if v.causality == "output"]
    fmi2 = fmi_version == "2.0"
    lines = ['<?xml version="1.0" encoding="UTF-8"?>']
    if fmi2:
        lines.append(f'<fmiModelDescription fmiVersion="2.0" modelName="{name}" guid="{guid}" '
                     'generationTool="rcci-cosim tests/cfmu.py" variableNamingConvention="flat" '
                     'numberOfEventIndicators="0">')
        lines.append(f'  <CoSimulation modelIdentifier="{name}" canHandleVariableCommunicationStepSize="true">')
        if sources:
            lines.append(f'    <SourceFiles><File name="{sources}"/></SourceFiles>')
        lines.append('  </CoSimulation>')
    else:
        lines.append(f'<fmiModelDescription fmiVersion="3.0" modelName="{name}" instantiationToken="{guid}" '
                     'generationTool="rcci-cosim tests/cfmu.py" variableNamingConvention="flat">')
        lines.append(f'  <CoSimulation modelIdentifier="{name}" canHandleVariableCommunicationStepSize="true"/>')
    lines += _unit_definitions(units)
    lines.append(f'  <DefaultExperiment startTime="0" stopTime="{100 * step_size!r}" stepSize="{step_size!r}"/>')
    lines.append('  <ModelVariables>')
    kinds = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean"}
    for vr, v in enumerate(variables):
        attrs = (f'name={quoteattr(v.name)} valueReference="{vr if fmi2 else vr + 1}" causality="{v.causality}" '
                 f'variability="{_variability(v)}"' + (' initial="exact"' if v.causality in ("output", "local") else ""))
        value = f'start="{_literal(v)}"' + (f' unit={quoteattr(v.unit)}' if v.unit and v.type == "Real" else "")
        lines.append(f'    <ScalarVariable {attrs}><{v.type} {value}/></ScalarVariable>' if fmi2
                     else f'    <{kinds[v.type]} {attrs} {value}/>')
    if not fmi2:
        lines.append(f'    <Float64 name="time" valueReference="{len(variables) + 1}" causality="independent" '
                     'variability="continuous"/>')
    lines.append('  </ModelVariables>')
    lines.append('  <ModelStructure>')
    if fmi2 and outputs:
        lines.append('    <Outputs>' + "".join(f'<Unknown index="{i + 1}" dependencies=""/>' for i in outputs)
                     + '</Outputs>')
    elif not fmi2:
        lines += [f'    <Output valueReference="{i + 1}" dependencies=""/>' for i in outputs]
    lines.append('  </ModelStructure>')
    lines.append('</fmiModelDescription>')
    return "\n".join(lines) + "\n"


_COMMON = r"""
#include <stdlib.h>
#include <string.h>
#include <stdio.h>
#include <math.h>
#define NV %(nv)d
#define NSLOTS %(nslots)d
typedef struct { double v[NSLOTS]; double start[NV]; void *env; void *logger; const char *name; int fmi3; } Inst;
static void log_error(Inst *inst, const char *text);
static void model_init(Inst *inst, double *v) { (void)inst; (void)v; %(init)s }
static int model_step(Inst *inst, double *v, double t, double h) { (void)inst; (void)v; (void)t; (void)h; %(step)s }
/* the six FMU-state calls of FMI version X (fmi2, fmi3), each an error: C its instance type, S its spelling of
   "FMUstate", D of "Deserialize" */
#define NO_FMU_STATES(EXPORT, X, C, S, D) \
EXPORT X##Status X##Get##S(C c, X##S *s) { return X##Error; } \
EXPORT X##Status X##Set##S(C c, X##S s) { return X##Error; } \
EXPORT X##Status X##Free##S(C c, X##S *s) { return X##Error; } \
EXPORT X##Status X##Serialized##S##Size(C c, X##S s, size_t *n) { return X##Error; } \
EXPORT X##Status X##Serialize##S(C c, X##S s, X##Byte b[], size_t n) { return X##Error; } \
EXPORT X##Status X##D##S(C c, const X##Byte b[], size_t n, X##S *s) { return X##Error; }
static const double START[NV] = { %(starts)s };
static Inst *new_inst(const char *name) {
    Inst *inst = (Inst *)calloc(1, sizeof(Inst));
    if (!inst) return NULL;
    memcpy(inst->v, START, sizeof(START));
    memcpy(inst->start, START, sizeof(START));
    inst->name = name;
    return inst;
}
"""

_FMI2 = r"""
#include "fmi2Functions.h"
static void log_error(Inst *inst, const char *text) {
    if (inst->logger) ((fmi2CallbackLogger)inst->logger)(inst->env, inst->name, fmi2Error, "error", "%%s", text);
}
FMI2_Export const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
FMI2_Export const char *fmi2GetVersion(void) { return fmi2Version; }
FMI2_Export fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]) { return fmi2OK; }
FMI2_Export fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String loc,
        const fmi2CallbackFunctions *cb, fmi2Boolean visible, fmi2Boolean loggingOn) {
    if (type != fmi2CoSimulation || strcmp(guid, "%(guid)s") != 0) return NULL;
    Inst *inst = new_inst(name);
    if (inst && cb && loggingOn) { inst->logger = (void *)cb->logger; inst->env = cb->componentEnvironment; }
    return inst;
}
FMI2_Export void fmi2FreeInstance(fmi2Component c) { free(c); }
FMI2_Export fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDef, fmi2Real tol, fmi2Real t0,
        fmi2Boolean stopDef, fmi2Real stop) { return fmi2OK; }
FMI2_Export fmi2Status fmi2EnterInitializationMode(fmi2Component c) { return fmi2OK; }
FMI2_Export fmi2Status fmi2ExitInitializationMode(fmi2Component c) { Inst *i = (Inst *)c; model_init(i, i->v); return fmi2OK; }
FMI2_Export fmi2Status fmi2Terminate(fmi2Component c) { return fmi2OK; }
FMI2_Export fmi2Status fmi2Reset(fmi2Component c) {
    Inst *i = (Inst *)c; memset(i->v, 0, sizeof(i->v)); memcpy(i->v, i->start, sizeof(i->start)); return fmi2OK; }
#define GETSET(T, Name, CONV_IN) \
FMI2_Export fmi2Status fmi2Get##Name(fmi2Component c, const fmi2ValueReference vr[], size_t n, T value[]) { \
    Inst *i = (Inst *)c; for (size_t k = 0; k < n; k++) { if (vr[k] >= NV) return fmi2Error; value[k] = (T)(i->v[vr[k]] CONV_IN); } return fmi2OK; } \
FMI2_Export fmi2Status fmi2Set##Name(fmi2Component c, const fmi2ValueReference vr[], size_t n, const T value[]) { \
    Inst *i = (Inst *)c; for (size_t k = 0; k < n; k++) { if (vr[k] >= NV) return fmi2Error; i->v[vr[k]] = (double)value[k]; } return fmi2OK; }
GETSET(fmi2Real, Real, )
GETSET(fmi2Integer, Integer, )
GETSET(fmi2Boolean, Boolean, != 0)
FMI2_Export fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String value[]) { return fmi2Error; }
FMI2_Export fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String value[]) { return fmi2Error; }
NO_FMU_STATES(FMI2_Export, fmi2, fmi2Component, FMUstate, DeSerialize)
FMI2_Export fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
        const fmi2ValueReference z[], size_t nz, const fmi2Real dv[], fmi2Real dz[]) { return fmi2Error; }
FMI2_Export fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
        const fmi2Integer order[], const fmi2Real value[]) { return fmi2Error; }
FMI2_Export fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
        const fmi2Integer order[], fmi2Real value[]) { return fmi2Error; }
FMI2_Export fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSet) {
    Inst *i = (Inst *)c; return (fmi2Status)model_step(i, i->v, t, h); }
FMI2_Export fmi2Status fmi2CancelStep(fmi2Component c) { return fmi2Error; }
FMI2_Export fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *v) { return fmi2Error; }
FMI2_Export fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *v) { return fmi2Error; }
FMI2_Export fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *v) { return fmi2Error; }
FMI2_Export fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *v) { return fmi2Error; }
FMI2_Export fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *v) { return fmi2Error; }
"""

_FMI3 = r"""
#include "fmi3Functions.h"
static void log_error(Inst *inst, const char *text) {
    if (inst->logger) ((fmi3LogMessageCallback)inst->logger)(inst->env, fmi3Error, "error", text);
}
#define VR(x) ((x) - 1)
FMI3_Export const char *fmi3GetVersion(void) { return fmi3Version; }
FMI3_Export fmi3Status fmi3SetDebugLogging(fmi3Instance c, fmi3Boolean on, size_t n, const fmi3String cat[]) { return fmi3OK; }
FMI3_Export fmi3Instance fmi3InstantiateCoSimulation(fmi3String name, fmi3String token, fmi3String loc,
        fmi3Boolean visible, fmi3Boolean loggingOn, fmi3Boolean eventMode, fmi3Boolean earlyReturn,
        const fmi3ValueReference req[], size_t nreq, fmi3InstanceEnvironment env, fmi3LogMessageCallback logger,
        fmi3IntermediateUpdateCallback update) {
    if (strcmp(token, "%(guid)s") != 0) return NULL;
    Inst *inst = new_inst(name);
    if (inst && loggingOn) { inst->logger = (void *)logger; inst->env = env; }
    if (inst) inst->fmi3 = 1;
    return inst;
}
FMI3_Export fmi3Instance fmi3InstantiateModelExchange(fmi3String name, fmi3String token, fmi3String loc,
        fmi3Boolean visible, fmi3Boolean loggingOn, fmi3InstanceEnvironment env, fmi3LogMessageCallback logger) { return NULL; }
FMI3_Export fmi3Instance fmi3InstantiateScheduledExecution(fmi3String name, fmi3String token, fmi3String loc,
        fmi3Boolean visible, fmi3Boolean loggingOn, fmi3InstanceEnvironment env, fmi3LogMessageCallback logger,
        fmi3ClockUpdateCallback cu, fmi3LockPreemptionCallback lp, fmi3UnlockPreemptionCallback up) { return NULL; }
FMI3_Export void fmi3FreeInstance(fmi3Instance c) { free(c); }
FMI3_Export fmi3Status fmi3EnterInitializationMode(fmi3Instance c, fmi3Boolean tolDef, fmi3Float64 tol,
        fmi3Float64 t0, fmi3Boolean stopDef, fmi3Float64 stop) { return fmi3OK; }
FMI3_Export fmi3Status fmi3ExitInitializationMode(fmi3Instance c) { Inst *i = (Inst *)c; model_init(i, i->v); return fmi3OK; }
FMI3_Export fmi3Status fmi3EnterEventMode(fmi3Instance c) { return fmi3OK; }
FMI3_Export fmi3Status fmi3Terminate(fmi3Instance c) { return fmi3OK; }
FMI3_Export fmi3Status fmi3Reset(fmi3Instance c) {
    Inst *i = (Inst *)c; memset(i->v, 0, sizeof(i->v)); memcpy(i->v, i->start, sizeof(i->start)); return fmi3OK; }
#define GETSET3(T, Name, CONV_IN) \
FMI3_Export fmi3Status fmi3Get##Name(fmi3Instance c, const fmi3ValueReference vr[], size_t n, T value[], size_t nv) { \
    Inst *i = (Inst *)c; for (size_t k = 0; k < n; k++) { if (vr[k] < 1 || vr[k] > NV) return fmi3Error; value[k] = (T)(i->v[VR(vr[k])] CONV_IN); } return fmi3OK; } \
FMI3_Export fmi3Status fmi3Set##Name(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const T value[], size_t nv) { \
    Inst *i = (Inst *)c; for (size_t k = 0; k < n; k++) { if (vr[k] < 1 || vr[k] > NV) return fmi3Error; i->v[VR(vr[k])] = (double)value[k]; } return fmi3OK; }
GETSET3(fmi3Float64, Float64, )
GETSET3(fmi3Int32, Int32, )
GETSET3(fmi3Boolean, Boolean, != 0)
#define UNSUPPORTED_GS(T, Name) \
FMI3_Export fmi3Status fmi3Get##Name(fmi3Instance c, const fmi3ValueReference vr[], size_t n, T value[], size_t nv) { return fmi3Error; } \
FMI3_Export fmi3Status fmi3Set##Name(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const T value[], size_t nv) { return fmi3Error; }
UNSUPPORTED_GS(fmi3Float32, Float32)
UNSUPPORTED_GS(fmi3Int8, Int8)
UNSUPPORTED_GS(fmi3UInt8, UInt8)
UNSUPPORTED_GS(fmi3Int16, Int16)
UNSUPPORTED_GS(fmi3UInt16, UInt16)
UNSUPPORTED_GS(fmi3UInt32, UInt32)
UNSUPPORTED_GS(fmi3Int64, Int64)
UNSUPPORTED_GS(fmi3UInt64, UInt64)
UNSUPPORTED_GS(fmi3String, String)
FMI3_Export fmi3Status fmi3GetBinary(fmi3Instance c, const fmi3ValueReference vr[], size_t n, size_t sizes[], fmi3Binary value[], size_t nv) { return fmi3Error; }
FMI3_Export fmi3Status fmi3SetBinary(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const size_t sizes[], const fmi3Binary value[], size_t nv) { return fmi3Error; }
FMI3_Export fmi3Status fmi3GetClock(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Clock value[]) { return fmi3Error; }
FMI3_Export fmi3Status fmi3SetClock(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Clock value[]) { return fmi3Error; }
FMI3_Export fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance c, fmi3ValueReference vr, size_t *n) { return fmi3Error; }
FMI3_Export fmi3Status fmi3GetVariableDependencies(fmi3Instance c, fmi3ValueReference d, size_t ei[], fmi3ValueReference iv[], size_t ii[], fmi3DependencyKind k[], size_t n) { return fmi3Error; }
NO_FMU_STATES(FMI3_Export, fmi3, fmi3Instance, FMUState, Deserialize)
FMI3_Export fmi3Status fmi3GetDirectionalDerivative(fmi3Instance c, const fmi3ValueReference u[], size_t nu, const fmi3ValueReference k[], size_t nk, const fmi3Float64 s[], size_t ns, fmi3Float64 sens[], size_t nsens) { return fmi3Error; }
FMI3_Export fmi3Status fmi3GetAdjointDerivative(fmi3Instance c, const fmi3ValueReference u[], size_t nu, const fmi3ValueReference k[], size_t nk, const fmi3Float64 s[], size_t ns, fmi3Float64 sens[], size_t nsens) { return fmi3Error; }
FMI3_Export fmi3Status fmi3EnterConfigurationMode(fmi3Instance c) { return fmi3Error; }
FMI3_Export fmi3Status fmi3ExitConfigurationMode(fmi3Instance c) { return fmi3Error; }
FMI3_Export fmi3Status fmi3GetIntervalDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Float64 iv[], fmi3IntervalQualifier q[]) { return fmi3Error; }
FMI3_Export fmi3Status fmi3GetIntervalFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3UInt64 cnt[], fmi3UInt64 res[], fmi3IntervalQualifier q[]) { return fmi3Error; }
FMI3_Export fmi3Status fmi3GetShiftDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Float64 s[]) { return fmi3Error; }
FMI3_Export fmi3Status fmi3GetShiftFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3UInt64 cnt[], fmi3UInt64 res[]) { return fmi3Error; }
FMI3_Export fmi3Status fmi3SetIntervalDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Float64 iv[]) { return fmi3Error; }
FMI3_Export fmi3Status fmi3SetIntervalFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3UInt64 cnt[], const fmi3UInt64 res[]) { return fmi3Error; }
FMI3_Export fmi3Status fmi3SetShiftDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Float64 s[]) { return fmi3Error; }
FMI3_Export fmi3Status fmi3SetShiftFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3UInt64 cnt[], const fmi3UInt64 res[]) { return fmi3Error; }
FMI3_Export fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance c) { return fmi3OK; }
FMI3_Export fmi3Status fmi3UpdateDiscreteStates(fmi3Instance c, fmi3Boolean *a, fmi3Boolean *b, fmi3Boolean *d, fmi3Boolean *e, fmi3Boolean *f, fmi3Float64 *g) {
    *a = fmi3False; *b = fmi3False; *d = fmi3False; *e = fmi3False; *f = fmi3False; *g = 0; return fmi3OK; }
FMI3_Export fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance c) { return fmi3Error; }
FMI3_Export fmi3Status fmi3CompletedIntegratorStep(fmi3Instance c, fmi3Boolean a, fmi3Boolean *b, fmi3Boolean *d) { return fmi3Error; }
FMI3_Export fmi3Status fmi3SetTime(fmi3Instance c, fmi3Float64 t) { return fmi3Error; }
FMI3_Export fmi3Status fmi3SetContinuousStates(fmi3Instance c, const fmi3Float64 x[], size_t n) { return fmi3Error; }
FMI3_Export fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance c, fmi3Float64 d[], size_t n) { return fmi3Error; }
FMI3_Export fmi3Status fmi3GetEventIndicators(fmi3Instance c, fmi3Float64 e[], size_t n) { return fmi3Error; }
FMI3_Export fmi3Status fmi3GetContinuousStates(fmi3Instance c, fmi3Float64 x[], size_t n) { return fmi3Error; }
FMI3_Export fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance c, fmi3Float64 x[], size_t n) { return fmi3Error; }
FMI3_Export fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance c, size_t *n) { *n = 0; return fmi3OK; }
FMI3_Export fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance c, size_t *n) { *n = 0; return fmi3OK; }
FMI3_Export fmi3Status fmi3EnterStepMode(fmi3Instance c) { return fmi3OK; }
FMI3_Export fmi3Status fmi3GetOutputDerivatives(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Int32 o[], fmi3Float64 v[], size_t nv) { return fmi3Error; }
FMI3_Export fmi3Status fmi3DoStep(fmi3Instance c, fmi3Float64 t, fmi3Float64 h, fmi3Boolean noSet,
        fmi3Boolean *eventNeeded, fmi3Boolean *terminate, fmi3Boolean *earlyReturn, fmi3Float64 *lastPoint) {
    Inst *i = (Inst *)c; int status = model_step(i, i->v, t, h);
    *eventNeeded = fmi3False; *terminate = fmi3False; *earlyReturn = fmi3False; *lastPoint = t + h;
    return (fmi3Status)status; }
FMI3_Export fmi3Status fmi3ActivateModelPartition(fmi3Instance c, fmi3ValueReference vr, fmi3Float64 t) { return fmi3Error; }
"""


def c_source(fmi_version: str, variables: Sequence[Var], init: str, step: str, guid: str, extra_slots: int = 0) -> str:
    starts = ", ".join(repr(float(v.start)) for v in variables) or "0"
    values = {"nv": len(variables), "nslots": len(variables) + extra_slots, "init": init, "step": step,
              "starts": starts, "guid": guid}
    return (_COMMON % values) + ((_FMI2 if fmi_version == "2.0" else _FMI3) % values)


def build_fmu(out_dir, name: str, variables: Sequence[Var], *, init: str = "", step: str = "return 0;",
              fmi_version: str = "2.0", extra_slots: int = 0, step_size: float = 0.12,
              binaries: Sequence[str] = ("native",), sources: bool = False, guid: Optional[str] = None,
              units: Optional[Mapping[str, Optional[Mapping[str, float]]]] = None) -> Path:
    """Generate, compile and zip the FMU ``out_dir/<name>.fmu`` (see the module docstring)."""
    if fmi_version not in ("2.0", "3.0"):
        raise ValueError(f"fmi_version {fmi_version!r}: 2.0 or 3.0")
    out_dir = Path(out_dir)
    work = out_dir / f"{name}_fmi{fmi_version[0]}_build"
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    guid = guid or "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, f"rcci-cosim-tests/{name}/{fmi_version}")) + "}"
    source = c_source(fmi_version, variables, init, step, guid, extra_slots)
    src_name = f"{name}.c"
    (work / src_name).write_text(source)
    md = model_description(fmi_version, name, variables, guid, step_size, src_name if sources else None, units)
    fmu = out_dir / f"{name}.fmu"
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("modelDescription.xml", md)
        for plat in binaries:
            if plat == "native":
                cc = compiler()
                if cc is None:
                    raise RuntimeError("no C compiler (cc or gcc) on PATH")
                lib = work / f"{name}.so"
                subprocess.run([cc, "-shared", "-fPIC", "-O2", "-I", str(HEADERS), "-o", str(lib),
                                str(work / src_name), "-lm"], check=True, capture_output=True, text=True)
                z.write(lib, f"binaries/{native_platform(fmi_version)}/{name}.so")
            else:
                suffix = ".dll" if plat.startswith("win") or "windows" in plat else ".so"
                z.writestr(f"binaries/{plat}/{name}{suffix}", b"not a library: a stand-in for another platform\n")
        if sources:
            z.writestr(f"sources/{src_name}", source)
            if fmi_version == "3.0":
                z.writestr("sources/buildDescription.xml",
                           '<?xml version="1.0" encoding="UTF-8"?>\n<fmiBuildDescription fmiVersion="3.0">\n'
                           f'  <BuildConfiguration modelIdentifier="{name}">\n    <SourceFileSet>\n'
                           f'      <SourceFile name="{src_name}"/>\n    </SourceFileSet>\n'
                           '  </BuildConfiguration>\n</fmiBuildDescription>\n')
    return fmu


def state_round_trip(fmu, fmi_version: str, advance, read, warmup: int = 50, n: int = 100):
    """The FMU-state round trip of an initialized ``fmu`` (a :class:`cosim.fmi.fmu_io.FMUInstance`):
    ``advance(k)`` sets cycle k's inputs and steps, ``read()`` returns the outputs to compare. After
    ``warmup`` cycles the state is saved and serialized; the next ``n`` cycles' outputs are returned three
    times, as arrays: run on, after restoring the saved state, after restoring the deserialized one."""
    import numpy as np

    slave = fmu.slave

    def cycles(k0):
        out = []
        for k in range(k0, k0 + n):
            advance(k)
            out.append([float(x) for x in read()])
        return np.array(out)

    for k in range(warmup):
        advance(k)
    state = slave.getFMUState()
    blob = slave.serializeFMUState(state)
    first = cycles(warmup)
    slave.setFMUState(state)
    restored = cycles(warmup)
    copy = slave.deserializeFMUState(blob) if fmi_version == "3" else slave.deSerializeFMUstate(blob)
    slave.setFMUState(copy)
    deserialized = cycles(warmup)
    slave.freeFMUState(state)
    slave.freeFMUState(copy)
    return first, restored, deserialized
