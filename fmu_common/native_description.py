"""modelDescription.xml (FMI 2.0 and 3.0), ``config.h`` and ``variables.c`` of a native FMU from its variable table.

Everything is a pure function of the table, the model's metadata and the
start values, so the same sources give the same files (byte-reproducible
builds): the instantiation token is a UUID derived from the description's
content, and no generation time is written.
"""
from __future__ import annotations

import hashlib
import math
import uuid
from dataclasses import dataclass
from typing import Mapping, Sequence, Tuple
from xml.sax.saxutils import quoteattr

from fmu_common.variables import UNIT_DEFINITIONS, Variable

GENERATION_TOOL = "rcci-cosim native build"
LOG_CATEGORIES = (
    ("logStatusWarning", "Log messages with status Warning."),
    ("logStatusDiscard", "Log messages with status Discard."),
    ("logStatusError", "Log messages with status Error."),
    ("logStatusFatal", "Log messages with status Fatal."),
    ("logAll", "Log all messages."),
)
FMI3_TYPES = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean", "String": "String"}


@dataclass(frozen=True)
class NativeModel:
    """What a native FMU's description needs besides its variables."""

    name: str  # modelName = modelIdentifier
    description: str
    author: str
    version: str
    variables: Sequence[Variable]
    starts: Mapping[str, object]  # name -> start value (every variable)
    initial_dependencies: Sequence[str]  # inputs the approx outputs depend on at initialization
    default_experiment: Mapping[str, float]  # start_time, stop_time, step_size [s]
    sources: Sequence[str]  # C files (FMI 2.0 <SourceFiles>, FMI 3.0 buildDescription.xml)


def _number(value) -> str:
    """A start value as XML text that reads back as the same float (shortest round trip); a string as it is."""
    if isinstance(value, str):
        return value
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    text = repr(float(value))
    return text[:-2] if text.endswith(".0") else text


def _unit_number(value: float) -> str:
    return str(int(value)) if float(value).is_integer() and abs(value) < 1e15 else repr(float(value))


def _units(model: NativeModel, indent: str, extra: Sequence[str] = ()) -> str:
    used = sorted({v.unit for v in model.variables if v.unit} | set(extra))
    lines = [f"{indent}<UnitDefinitions>"]
    for name in used:
        attrs = " ".join(f"{k}={quoteattr(_unit_number(x))}" for k, x in UNIT_DEFINITIONS[name].items())
        lines += [f"{indent}  <Unit name={quoteattr(name)}>", f"{indent}    <BaseUnit {attrs}/>", f"{indent}  </Unit>"]
    return "\n".join(lines + [f"{indent}</UnitDefinitions>"])


def _categories(indent: str) -> str:
    rows = [f"{indent}  <Category name={quoteattr(n)} description={quoteattr(d)}/>" for n, d in LOG_CATEGORIES]
    return "\n".join([f"{indent}<LogCategories>", *rows, f"{indent}</LogCategories>"])


def _experiment(model: NativeModel, indent: str) -> str:
    e = model.default_experiment
    return (f'{indent}<DefaultExperiment startTime="{_number(e["start_time"])}" '
            f'stopTime="{_number(e["stop_time"])}" stepSize="{_number(e["step_size"])}"/>')


def _no_start(v: Variable, start) -> bool:
    """An output starting at NaN (no value: e.g. a black-box model's estimate) is written without a start
    value, ``initial="calculated"`` (XML has no NaN; FMI allows no start there)."""
    return v.causality == "output" and isinstance(start, float) and math.isnan(start)


def _initial(v: Variable, start) -> str:
    return "calculated" if _no_start(v, start) else v.initial


def _attributes(v: Variable, vr: int, start) -> str:
    attrs = [f"name={quoteattr(v.name)}", f'valueReference="{vr}"', f"description={quoteattr(v.description)}",
             f'causality="{v.fmi_causality}"']
    if v.variability:
        attrs.append(f'variability="{v.variability}"')
    if _initial(v, start):
        attrs.append(f'initial="{_initial(v, start)}"')
    return " ".join(attrs)


def _start_attribute(v: Variable, start) -> str:
    return "" if _no_start(v, start) else f" start={quoteattr(_number(start))}"


def _initial_unknowns(model: NativeModel):
    """Outputs recomputed at initialization (approx or calculated)."""
    return [v for v in model.variables if v.causality == "output" and _initial(v, model.starts[v.name]) != "exact"]


def token(model: NativeModel, fmi_version: str) -> str:
    """The instantiation token (GUID): a UUID from the description's content."""
    body = _fmi2_body(model, "{token}") if fmi_version == "2" else _fmi3_body(model, "{token}")
    return "{" + str(uuid.UUID(bytes=hashlib.sha256(body.encode()).digest()[:16], version=5)) + "}"


def _fmi2_body(model: NativeModel, guid: str) -> str:
    rows = []
    for vr, v in enumerate(model.variables):
        unit = f" unit={quoteattr(v.unit)}" if v.unit else ""
        start = model.starts[v.name]
        rows += [f"    <ScalarVariable {_attributes(v, vr, start)}>",
                 f"      <{v.type}{_start_attribute(v, start)}{unit}/>",
                 "    </ScalarVariable>"]
    index = {v.name: i for i, v in enumerate(model.variables, start=1)}
    outputs = [v for v in model.variables if v.causality == "output"]
    deps = " ".join(str(index[n]) for n in model.initial_dependencies)
    structure = ["    <Outputs>", *(f'      <Unknown index="{index[v.name]}" dependencies=""/>' for v in outputs),
                 "    </Outputs>", "    <InitialUnknowns>",
                 *(f'      <Unknown index="{index[v.name]}" dependencies="{deps}"/>' for v in _initial_unknowns(model)),
                 "    </InitialUnknowns>"]
    sources = "\n".join(f"      <File name={quoteattr(f)}/>" for f in model.sources)
    return "\n".join([
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<fmiModelDescription fmiVersion="2.0" modelName={quoteattr(model.name)} guid={quoteattr(guid)} '
        f'generationTool={quoteattr(GENERATION_TOOL)} variableNamingConvention="structured" '
        f'description={quoteattr(model.description)} author={quoteattr(model.author)} '
        f'version={quoteattr(model.version)} numberOfEventIndicators="0">',
        f'  <CoSimulation modelIdentifier={quoteattr(model.name)} needsExecutionTool="false" '
        'canHandleVariableCommunicationStepSize="true" canInterpolateInputs="false" '
        'canBeInstantiatedOnlyOncePerProcess="false" canNotUseMemoryManagementFunctions="true" '
        'canGetAndSetFMUstate="true" canSerializeFMUstate="true">',
        "    <SourceFiles>", sources, "    </SourceFiles>",
        "  </CoSimulation>",
        _units(model, "  "), _categories("  "), _experiment(model, "  "),
        "  <ModelVariables>", *rows, "  </ModelVariables>",
        "  <ModelStructure>", *structure, "  </ModelStructure>",
        "</fmiModelDescription>", ""])


def fmi2_model_description(model: NativeModel) -> str:
    return _fmi2_body(model, token(model, "2"))


def _fmi3_body(model: NativeModel, instantiation_token: str) -> str:
    rows = ['    <Float64 name="time" valueReference="{}" causality="independent" variability="continuous" '
            'description="simulation time [s]" unit="s"/>'.format(len(model.variables))]
    for vr, v in enumerate(model.variables):
        unit = f" unit={quoteattr(v.unit)}" if v.unit else ""
        start = model.starts[v.name]
        if v.type == "String":  # FMI 3.0: the start value is a child element
            rows.append(f"    <String {_attributes(v, vr, start)}><Start value={quoteattr(start)}/></String>")
            continue
        rows.append(f"    <{FMI3_TYPES[v.type]} {_attributes(v, vr, start)}{_start_attribute(v, start)}{unit}/>")
    vrs = {v.name: i for i, v in enumerate(model.variables)}
    deps = " ".join(str(vrs[n]) for n in model.initial_dependencies)
    outputs = [v for v in model.variables if v.causality == "output"]
    structure = [*(f'    <Output valueReference="{vrs[v.name]}" dependencies=""/>' for v in outputs),
                 *(f'    <InitialUnknown valueReference="{vrs[v.name]}" dependencies="{deps}"/>'
                   for v in _initial_unknowns(model))]
    return "\n".join([
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<fmiModelDescription fmiVersion="3.0" modelName={quoteattr(model.name)} '
        f'instantiationToken={quoteattr(instantiation_token)} generationTool={quoteattr(GENERATION_TOOL)} '
        f'variableNamingConvention="structured" description={quoteattr(model.description)} '
        f'author={quoteattr(model.author)} version={quoteattr(model.version)}>',
        f'  <CoSimulation modelIdentifier={quoteattr(model.name)} needsExecutionTool="false" '
        'canHandleVariableCommunicationStepSize="true" canBeInstantiatedOnlyOncePerProcess="false" '
        'canGetAndSetFMUState="true" canSerializeFMUState="true" providesIntermediateUpdate="false" '
        'canReturnEarlyAfterIntermediateUpdate="false" fixedInternalStepSize="0" hasEventMode="false"/>',
        _units(model, "  ", extra=("s",)), _categories("  "), _experiment(model, "  "),
        "  <ModelVariables>", *rows, "  </ModelVariables>",
        "  <ModelStructure>", *structure, "  </ModelStructure>",
        "</fmiModelDescription>", ""])


def fmi3_model_description(model: NativeModel) -> str:
    """FMI 3.0: the same variables and value references, plus ``time`` (independent) after them."""
    return _fmi3_body(model, token(model, "3"))


def build_description(model: NativeModel, sets: Sequence[Tuple[Sequence[str], str]],
                      include_dirs: Sequence[str] = (".",)) -> str:
    """FMI 3.0 ``sources/buildDescription.xml``: one source-file set per ``(C files, compiler options)`` of
    ``sets`` (the files of one set take the same flags), each with ``include_dirs`` (inside sources/)."""
    rows = []
    for files, options in sets:
        if not files:
            continue
        attrs = f' compilerOptions={quoteattr(options)}' if options else ""
        rows += [f'    <SourceFileSet language="C99"{attrs}>',
                 *(f"      <SourceFile name={quoteattr(f)}/>" for f in files),
                 *(f"      <IncludeDirectory name={quoteattr(d)}/>" for d in include_dirs),
                 "    </SourceFileSet>"]
    return "\n".join([
        '<?xml version="1.0" encoding="UTF-8"?>',
        '<fmiBuildDescription fmiVersion="3.0">',
        f'  <BuildConfiguration modelIdentifier={quoteattr(model.name)}>',
        *rows,
        '    <Library name="m"/>',
        "  </BuildConfiguration>",
        "</fmiBuildDescription>", ""])


_C_TYPES = {"Real": "FMU_REAL", "Integer": "FMU_INTEGER", "Boolean": "FMU_BOOLEAN", "String": "FMU_STRING"}
_C_CAUSALITIES = {"input": "FMU_INPUT", "output": "FMU_OUTPUT", "parameter": "FMU_PARAMETER", "local": "FMU_LOCAL"}
_C_VARIABILITIES = {None: "FMU_CONTINUOUS", "discrete": "FMU_DISCRETE", "fixed": "FMU_FIXED", "tunable": "FMU_TUNABLE",
                    "constant": "FMU_CONSTANT"}


def _c_initial(v: Variable, start) -> str:
    if v.causality == "parameter":
        return "FMU_EXACT"
    return {None: "FMU_INITIAL_NONE", "exact": "FMU_EXACT", "approx": "FMU_APPROX",
            "calculated": "FMU_CALCULATED"}[_initial(v, start)]


def _c_double(value) -> str:
    if isinstance(value, str):
        return "0.0"  # a String's value is its text
    if isinstance(value, float) and math.isnan(value):
        return "NAN"
    return repr(float(value)) if not isinstance(value, bool) else ("1.0" if value else "0.0")


def _c_text(value) -> str:
    """A C string literal of a String's value (NULL for numbers)."""
    if not isinstance(value, str):
        return "NULL"
    return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'


def c_name(name: str) -> str:
    """The C identifier of a variable name: other characters than letters, digits and _ become _
    (``CA50_ref_preview[1]`` -> ``CA50_ref_preview_1_``)."""
    return "".join(ch if ch.isalnum() or ch == "_" else "_" for ch in name)


def config_h(model: NativeModel, fmi_version: str) -> str:
    """The C constants of the table: model name, token, value references (VR_<name>, :func:`c_name`)."""
    vrs = "\n".join(f"#define VR_{c_name(v.name)} {i}" for i, v in enumerate(model.variables))
    return "\n".join([
        f"/* {model.name}: generated from its variable table by fmu_common/native_description.py */",
        "#ifndef CONFIG_H", "#define CONFIG_H", "",
        f'#define FMU_MODEL_NAME "{model.name}"',
        f'#define FMU_INSTANTIATION_TOKEN "{token(model, fmi_version)}"',
        f"#define FMU_N_VARIABLES {len(model.variables)}", "", vrs, "", "#endif", ""])


def variables_c(model: NativeModel) -> str:
    """fmu_variables[]: name, type, causality, variability, initial, start, unit of each variable."""
    rows = [f'    {{"{v.name}", {_C_TYPES[v.type]}, {_C_CAUSALITIES[v.fmi_causality]}, '
            f'{_C_VARIABILITIES[v.variability]}, {_c_initial(v, model.starts[v.name])}, '
            f'{_c_double(model.starts[v.name])}, "{v.unit or ""}", {_c_text(model.starts[v.name])}}},'
            for v in model.variables]
    return "\n".join([
        f"/* {model.name}: generated from its variable table by fmu_common/native_description.py */",
        "#include <math.h>", "#include <stddef.h>", "", '#include "fmu_model.h"', "",
        "const FmuVariable fmu_variables[FMU_N_VARIABLES] = {", *rows, "};", ""])

