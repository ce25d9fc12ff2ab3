"""``rcci-cosim export-ssp``: the closed loop as an SSP 1.0 file, and running it with fmpy.ssp.

The file
--------
An ``.ssp`` is a zip of ``SystemStructure.ssd`` and ``resources/<FMU>.fmu``.
Our SSD holds one system ``loop`` with two components, ``controller`` (listed
first) and ``plant``, and:

* connectors: the controller's inputs ``CA50``, ``IMEP`` and outputs ``SOI``,
  ``FQ``, ``CA50_adm``, ``IMEP_adm``, ``T_soc_est``, ``P_soc_est``, ``status``
  (those it has); the plant's inputs ``SOI``, ``FQ`` and outputs ``CA50``,
  ``IMEP``, ``T_soc``, ``P_soc``, ``SOC``, ``misfire``, ``cycle`` (those it has),
  typed and with units;
* connections: controller.SOI/FQ -> plant.SOI/FQ, plant.CA50/IMEP ->
  controller.CA50/IMEP;
* parameter bindings (inline ``ssv:ParameterSet`` per component): the
  scenario's operating conditions, seed and ``[plant]`` parameters, its
  ``[controller]`` parameters with ``N_e``, and ``--set`` overrides, as the
  master would apply them; and the targets as bound start values of the
  controller inputs ``CA50_ref``, ``IMEP_ref`` and of its preview inputs
  ``CA50_ref_preview[j]``, ``IMEP_ref_preview[j]`` (those it has: the same
  constant targets, so ``preview`` changes nothing);
* ``DefaultExperiment`` start and stop time, with the communication step (one
  engine cycle, ``h = 120/N_e`` s) and the cycle count in an annotation
  (``type="org.rcci-cosim.experiment"``): SSP 1.0 has no step-size attribute.

FMI 3.0: refused with a one-line error (exit 2). The SSD schema would take
an FMI 3.0 component (its type is a MIME string), but fmpy.ssp 0.3.32, which
runs the file, instantiates FMI 1.0 and 2.0 components only, and SSP 1.0
predates FMI 3.0.

Targets: SSP 1.0 has no time tables, so the exported loop runs with constant
targets: those of one cycle of the scenario (``--target-cycle``, default 1).
They are start values of the controller inputs and not connectors, so a
master never overwrites them (fmpy.ssp sets every input *connector* in every
step). A scenario whose targets vary is exported with a note saying so.

fmpy.ssp (0.3.32), measured and read in ``fmpy/ssp/simulation.py``
--------------------------------------------------------------------
``simulate_ssp`` is a fixed-step Jacobi master. It validates the SSD against
the schema, ignores the DefaultExperiment (``stop_time`` and ``step_size``
are arguments, default 1 s and 1 % of it) and the parameter bindings (a
``parameter_set`` argument is applied instead, names prefixed with the
component path: :func:`parameter_set` builds it from our bindings; it sets
Real/Integer right but turns every Boolean into true and cannot set String),
accumulates time (``time += step_size`` while ``time < stop_time``: give
``stop_time = (n - 1/2) h`` for exactly n steps), records each row at the
step's *start* time with the values *after* the step and the connections,
and initializes every connector to 0.0: in the first step both FMUs get zero
inputs (a plant cycle with SOI = FQ = 0, a controller update with a zero
measurement), instead of the other FMU's initial outputs. That first step
makes its trajectory differ from any master that propagates initial values
(ours does), so it cannot equal our results.

:func:`simulate` therefore runs the file with fmpy.ssp's own parser
(``read_ssd``, schema-validated), connection resolution, ``instantiate_fmu``
and ``do_step`` and the same Jacobi loop, with two documented changes:
initialization in the SSD's component order (a component's connected inputs
start at the outputs of the components initialized before it; then every
connector starts at its FMU's value), and ``t_k = t0 + k h`` instead of an
accumulated time. Rows keep fmpy's layout (time = the step's start time,
connector values after the step and its connections). Its results equal our
master in ``jacobi`` order to round-off (the comparison in
tests/test_ssp.py); :func:`simulate_fmpy` runs the unmodified
``fmpy.ssp.simulation.simulate_ssp`` for comparison.

Alignment with our CSV (cycle k = 1..n): fmpy row ``i`` (time ``t_i``)
holds the plant outputs of cycle ``i+1`` and the controller outputs computed
in step ``i+1``, i.e. the commands ``SOI``, ``FQ`` applied in cycle ``i+2`` and
the admissible references of cycle ``i+2`` (our CSV lists a command in the row
of the cycle it is applied in).
"""
from __future__ import annotations

import zipfile
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Dict, List, Mapping, Optional, Tuple
from xml.etree.ElementTree import Element, SubElement, register_namespace, tostring

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
}
ANNOTATION_TYPE = "org.rcci-cosim.experiment"
CONTROLLER_IN = ("CA50", "IMEP")
CONTROLLER_OUT = ("SOI", "FQ", "CA50_adm", "IMEP_adm", "T_soc_est", "P_soc_est", "status")
PLANT_IN = ("SOI", "FQ")
PLANT_OUT = ("CA50", "IMEP", "T_soc", "P_soc", "SOC", "misfire", "cycle")
CONNECTIONS = (("controller", "SOI", "plant", "SOI"), ("controller", "FQ", "plant", "FQ"),
               ("plant", "CA50", "controller", "CA50"), ("plant", "IMEP", "controller", "IMEP"))


for _prefix, _uri in NS.items():
    register_namespace(_prefix, _uri)


def _q(prefix: str, tag: str) -> str:
    return f"{{{NS[prefix]}}}{tag}"


def _literal(kind: str, value) -> str:
    if kind == "Real":
        return repr(float(value))
    if kind in ("Integer", "Enumeration"):
        f = float(value)
        if not f.is_integer():
            raise ValueError(f"{value!r} is not a whole number")
        return str(int(f))
    if kind == "Boolean":
        if isinstance(value, str):
            if value.lower() in ("true", "1"):
                return "true"
            if value.lower() in ("false", "0"):
                return "false"
            raise ValueError(f"{value!r} is not a Boolean")
        return "true" if value else "false"
    return str(value)


@dataclass
class Export:
    path: Path
    h: float
    cycles: int
    t0: float
    targets: Dict[str, float]
    parameters: Dict[str, Dict[str, object]] = field(default_factory=dict)  # component -> name -> value (FMU type)
    notes: List[str] = field(default_factory=list)


def export(plant, controller, scenario, out, *, cycles: Optional[int] = None,
           overrides: Optional[Mapping[str, Mapping[str, object]]] = None, target_cycle: int = 1,
           t0: float = 0.0, cmap=None) -> Export:
    """Write the closed loop of ``plant`` and ``controller`` over ``scenario`` as an SSP 1.0 file ``out``;
    through the connection map ``cmap`` the FMUs' own names and conversions (:func:`_connections`)."""
    from cosim.loop.plan import make_plan

    plant, controller, out = Path(plant), Path(controller), Path(out)
    if target_cycle < 1:
        raise ValueError(f"--target-cycle {target_cycle}: must be >= 1")
    # fmpy.ssp and cosim.tools.ssp.simulate step Jacobi: two cycles of loop delay
    plan = make_plan(plant, controller, scenario, order="jacobi", cmap=cmap, overrides=overrides, cycles=cycles,
                     t0=t0)
    sides = {"plant": plan.plant, "controller": plan.controller}
    mds = {"plant": plan.plant.description, "controller": plan.controller.description}
    _require_fmi2(sides)
    variables = {"plant": plan.plant.variables, "controller": plan.controller.variables}
    h, n_cycles = plan.h, plan.cycles
    notes: List[str] = []
    # the master gives the controller the target of the cycle its command is for (k+1)
    targets = {name: scenario.target(name, target_cycle) for name in ("CA50", "IMEP")}
    varying = [n for n in ("CA50", "IMEP") if len({v for _, v in scenario.targets[n]}) > 1]
    if varying:
        notes.append(f"scenario {scenario.name}: target(s) {', '.join(varying)} vary; SSP 1.0 has no time tables, "
                     f"so the loop is exported with the constant targets of cycle {target_cycle} "
                     f"(CA50 = {targets['CA50']:g} CAD, IMEP = {targets['IMEP']:g} kPa)")

    def typed(side, values: Mapping[str, object]) -> Dict[str, Tuple[str, str]]:
        return {name: (side.kind(name), _literal(side.kind(name), value)) for name, value in values.items()}

    p_params = typed(plan.plant, plan.plant_parameters)
    # the preview inputs (if the controller has them) get the same constant targets
    bound = {f"{n}_ref": v for n, v in targets.items()}
    bound.update({pv: targets[pv.split("_", 1)[0]] for pv in plan.preview_inputs})
    c_params = typed(plan.controller, {**plan.controller_parameters, **plan.controller.parameters(bound)})

    # -- SystemStructure.ssd
    root = Element(_q("ssd", "SystemStructureDescription"),
                   {"version": "1.0", "name": f"rcci_loop_{scenario.name}", "generationTool": "rcci-cosim",
                    "generationDateAndTime": datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
                    "description": f"closed loop {mds['plant'].modelName} + {mds['controller'].modelName}, "
                                   f"scenario {scenario.name}, constant targets CA50 = {targets['CA50']:g} CAD, "
                                   f"IMEP = {targets['IMEP']:g} kPa, step = one engine cycle ({h:g} s)"})
    system = SubElement(root, _q("ssd", "System"), {"name": "loop", "description": scenario.description or scenario.name})
    elements = SubElement(system, _q("ssd", "Elements"))
    sources: Dict[str, str] = {}
    for role, path, ins, outs, params in (("controller", controller, CONTROLLER_IN, CONTROLLER_OUT, c_params),
                                          ("plant", plant, PLANT_IN, PLANT_OUT, p_params)):
        _add_component(elements, role, path, ins, outs, params, sides[role], sources, scenario.name)
    _connections(SubElement(system, _q("ssd", "Connections")), sides, notes)
    units = _units(mds)
    if units is not None:
        root.append(units)
    de = SubElement(root, _q("ssd", "DefaultExperiment"), {"startTime": repr(float(t0)),
                                                           "stopTime": repr(t0 + n_cycles * h)})
    ann = SubElement(SubElement(de, _q("ssd", "Annotations")), _q("ssc", "Annotation"), {"type": ANNOTATION_TYPE})
    SubElement(ann, "Experiment", {"stepSize": repr(h), "cycles": str(n_cycles), "master": "fixed-step",
                                   "note": "one communication step = one engine cycle (120/N_e s)"})

    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(out.suffix + ".tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("SystemStructure.ssd", b'<?xml version="1.0" encoding="UTF-8"?>\n' + tostring(root))
        zf.write(controller, f"resources/{sources['controller']}")
        zf.write(plant, f"resources/{sources['plant']}")
    tmp.replace(out)
    params = {role: {n: val for n, (_, val) in ps.items()} for role, ps in (("plant", p_params), ("controller", c_params))}
    return Export(out, h, n_cycles, t0, targets, params, notes)


def _require_fmi2(sides) -> None:
    """ValueError (exit 2) for an FMI 3.0 side (module doc)."""
    from cosim.fmi.fmu_io import fmi_major

    for role, side in sides.items():
        md = side.description
        if fmi_major(md) != "2":
            raise ValueError(f"{role} FMU {side.path}: FMI {md.fmiVersion}: the SSP 1.0 export takes "
                             "FMI 2.0 components only (SSP 1.0 is of the FMI 2.0 era, and fmpy.ssp 0.3.32, which "
                             "runs and checks the exported file, instantiates FMI 1.0/2.0 components only); "
                             "co-simulate it with `rcci-cosim run` instead")


def _connections(parent: Element, sides, notes: List[str]) -> None:
    """The loop's :data:`CONNECTIONS` under the FMUs' own names; where the two ends convert differently
    (a unit, the map's scale/offset) with the conversion as an ``ssc:LinearTransformation`` (noted)."""
    for se, sc_, ee, ec in CONNECTIONS:
        start, end = sides[se].link(sc_), sides[ee].link(ec)
        conn = SubElement(parent, _q("ssd", "Connection"),
                          {"startElement": se, "startConnector": start.name, "endElement": ee, "endConnector": end.name})
        # end FMU value = (start.scale * v + start.offset - end.offset) / end.scale
        factor, offset = start.scale / end.scale, (start.offset - end.offset) / end.scale
        if (factor, offset) != (1.0, 0.0):
            SubElement(conn, _q("ssc", "LinearTransformation"), {"factor": repr(factor), "offset": repr(offset)})
            notes.append(f"{se}.{start.name} -> {ee}.{end.name}: converted by an ssc:LinearTransformation (factor "
                         f"{factor:g}, offset {offset:g}), which fmpy.ssp 0.3.32 does not apply")


def _unit(v) -> Optional[str]:
    return v.unit or (v.declaredType.unit if v.declaredType is not None else None)


def _add_component(elements: Element, role: str, path: Path, ins, outs, params: Mapping[str, Tuple[str, str]],
                   side, sources: Dict[str, str], scenario_name: str) -> None:
    """The ssd:Component of one FMU (``role``, its :class:`cosim.loop.plan.SidePlan` ``side``) under ``elements``:
    its connectors under the FMU's own names and its parameter bindings; ``sources`` (role -> file name in
    resources/) gets its file."""
    from cosim.fmi.fmu_io import FMUError

    name = f"{path.stem}.fmu" if f"{path.stem}.fmu" not in sources.values() else f"{role}_{path.stem}.fmu"
    sources[role] = name
    comp = SubElement(elements, _q("ssd", "Component"),
                      {"name": role, "type": "application/x-fmu-sharedlibrary", "source": f"resources/{name}"})
    variables = side.variables
    conns = SubElement(comp, _q("ssd", "Connectors"))
    for kind, names in (("input", ins), ("output", outs)):
        for n in names:
            v = variables.get(side.link(n).name)
            if v is None:
                if kind == "input":
                    raise FMUError(f"{role} FMU {path}: has no input {n!r}")
                continue
            c = SubElement(conns, _q("ssd", "Connector"), {"name": v.name, "kind": kind})
            unit = _unit(v)
            kind_ = "Integer" if v.type == "Enumeration" else v.type
            SubElement(c, _q("ssc", kind_), {"unit": unit} if unit and kind_ == "Real" else {})
    if params:
        bindings = SubElement(comp, _q("ssd", "ParameterBindings"))
        binding = SubElement(bindings, _q("ssd", "ParameterBinding"))
        values = SubElement(binding, _q("ssd", "ParameterValues"))
        pset = SubElement(values, _q("ssv", "ParameterSet"), {"version": "1.0", "name": f"{role}_{scenario_name}"})
        plist = SubElement(pset, _q("ssv", "Parameters"))
        for pname, (kind, lit) in params.items():
            p = SubElement(plist, _q("ssv", "Parameter"), {"name": pname})
            attrs = {"value": lit}
            v = variables[pname]
            unit = _unit(v)
            if kind == "Real" and unit:
                attrs["unit"] = unit
            SubElement(p, _q("ssv", "Integer" if kind == "Enumeration" else kind), attrs)


def _units(mds) -> Optional[Element]:
    seen: Dict[str, object] = {}
    for md in mds.values():
        for u in getattr(md, "unitDefinitions", []) or []:
            seen.setdefault(u.name, u)
    if not seen:
        return None
    units = Element(_q("ssd", "Units"))
    for name, u in seen.items():
        unit = SubElement(units, _q("ssc", "Unit"), {"name": name})
        bu = u.baseUnit
        attrs = {}
        if bu is not None:
            for k in ("kg", "m", "s", "A", "K", "mol", "cd", "rad"):
                if getattr(bu, k, 0):
                    attrs[k] = str(int(getattr(bu, k)))
            if getattr(bu, "factor", 1.0) != 1.0:
                attrs["factor"] = repr(float(bu.factor))
            if getattr(bu, "offset", 0.0) != 0.0:
                attrs["offset"] = repr(float(bu.offset))
        SubElement(unit, _q("ssc", "BaseUnit"), attrs)
    return units


# -- validation -------------------------------------------------------------------------
def schema_file() -> Path:
    import fmpy

    return Path(fmpy.__file__).parent / "ssp" / "schema" / "SystemStructureDescription.xsd"


def validate(path) -> List[str]:
    """Problems of an .ssp: layout (SSD, referenced resources) and the SSD against fmpy's SSP 1.0 schema."""
    from lxml import etree

    path = Path(path)
    if not zipfile.is_zipfile(path):
        return [f"{path}: not a zip archive"]
    problems = []
    with zipfile.ZipFile(path) as zf:
        names = set(zf.namelist())
        if "SystemStructure.ssd" not in names:
            return [f"{path}: no SystemStructure.ssd"]
        tree = etree.fromstring(zf.read("SystemStructure.ssd"))
    schema = etree.XMLSchema(file=str(schema_file()))
    if not schema.validate(tree):
        problems += [f"SystemStructure.ssd line {e.line}: {e.message}" for e in schema.error_log]
    for comp in tree.iter(_q("ssd", "Component")):
        src = comp.get("source")
        if src not in names:
            problems.append(f"component {comp.get('name')}: source {src} is not in the archive")
    return problems


# -- running the SSP with fmpy.ssp ----------------------------------------------------------
def experiment(path) -> Dict[str, float]:
    """startTime, stopTime, stepSize, cycles of our SSD's DefaultExperiment (with its annotation)."""
    from lxml import etree

    with zipfile.ZipFile(path) as zf:
        tree = etree.fromstring(zf.read("SystemStructure.ssd"))
    de = tree.find("ssd:DefaultExperiment", NS)
    if de is None:
        raise ValueError(f"{path}: no DefaultExperiment")
    out = {"startTime": float(de.get("startTime", 0.0)), "stopTime": float(de.get("stopTime"))}
    ann = de.find(f"ssd:Annotations/ssc:Annotation[@type='{ANNOTATION_TYPE}']/Experiment", NS)
    if ann is None:
        raise ValueError(f"{path}: no {ANNOTATION_TYPE} annotation with the step size")
    out["stepSize"] = float(ann.get("stepSize"))
    out["cycles"] = int(ann.get("cycles"))
    return out


def parameter_set(ssd):
    """One fmpy ParameterSet with every component's bound values, names ``<component>.<variable>``,
    values converted to Python types (fmpy's set_value makes every string Boolean true)."""
    from fmpy.ssp.ssd import Parameter, ParameterSet, find_components

    out = ParameterSet(name="bindings")
    for comp in find_components(ssd.system):
        for binding in comp.parameterBindings:
            for pset in binding.parameterValues:
                for p in pset.parameters:
                    if p.type == "Real":
                        value = float(p.value)
                    elif p.type in ("Integer", "Enumeration"):
                        value = int(p.value)
                    elif p.type == "Boolean":
                        value = 1.0 if str(p.value).lower() in ("true", "1") else 0.0
                    else:
                        raise ValueError(f"{comp.name}.{p.name}: fmpy.ssp cannot set {p.type} parameters")
                    out.parameters.append(Parameter(name=f"{comp.name}.{p.name}", type=p.type, value=value))
    return out


def simulate(path, cycles: Optional[int] = None):
    """Run the SSP with fmpy.ssp's parser and step functions (see the module doc); a structured array."""

    import numpy as np
    from fmpy import extract
    from fmpy.ssp.simulation import add_path, do_step, get_value, instantiate_fmu
    from fmpy.ssp.ssd import ParameterSet, find_components, find_connectors, get_connections, read_ssd

    from cosim.fmi import fmu_io

    exp = experiment(path)
    t0, h = exp["startTime"], exp["stepSize"]
    n = int(cycles if cycles is not None else exp["cycles"])
    ssd = read_ssd(str(path))  # validates against the schema
    add_path(ssd.system)
    components = find_components(ssd.system)
    connectors = find_connectors(ssd.system)
    connections = get_connections(ssd.system)
    params = parameter_set(ssd)
    unzip = extract(str(path))
    fmu_io.remove_at_exit(unzip)
    fmu_io.loaded_any = True  # pythonfmu FMUs: leave through fmu_io.exit_process
    feeding = {id(end): start for start, end in connections}
    done: List = []
    try:
        for comp in components:  # SSD order: the controller first, then the plant
            own = ParameterSet(name=comp.name, parameters=[p for p in params.parameters
                                                            if p.name.startswith(comp.name + ".")])
            for c in comp.connectors:  # inputs fed by an FMU initialized before this one
                start = feeding.get(id(c))
                if c.kind == "input" and start is not None and any(start.parent is d for d in done):
                    own.parameters.append(_param(f"{comp.name}.{c.name}", start.value))
            instantiate_fmu(comp, unzip, t0, t0 + n * h, own)
            if getattr(comp, "unzipdir", None):  # fmpy extracted the component's FMU here
                fmu_io.remove_at_exit(comp.unzipdir)
            for c in comp.connectors:
                if c.kind == "output":
                    c.value = get_value(comp, c.name)
            done.append(comp)
        for c in connectors:
            if c.kind == "input":
                start = feeding.get(id(c))
                c.value = start.value if start is not None else get_value(c.parent, c.name)
        rows = []
        for k in range(1, n + 1):
            t = t0 + (k - 1) * h
            for comp in components:
                do_step(comp, t, h)
            for start, end in connections:
                end.value = start.value
            rows.append(tuple([t] + [c.value for c in connectors]))
    finally:
        for comp in components:
            fmu = getattr(comp, "fmu", None)
            if fmu is not None:
                for fn in (fmu.terminate, fmu.freeInstance):
                    try:
                        fn()
                    except Exception:
                        pass
    dtype = [("time", np.float64)]
    for c, value in zip(connectors, rows[0][1:]):
        dtype.append((c.path, np.bool_ if isinstance(value, bool) else np.int32 if isinstance(value, int)
                      else np.float64))
    return np.array(rows, dtype=np.dtype(dtype))


def _param(name: str, value):
    from fmpy.ssp.ssd import Parameter

    return Parameter(name=name, type="Real", value=value)


def simulate_fmpy(path, cycles: Optional[int] = None):
    """The unmodified ``fmpy.ssp.simulation.simulate_ssp`` with our experiment and bindings
    (``stop_time = t0 + (n - 1/2) h`` for exactly n steps of its accumulated time)."""
    from fmpy.ssp.simulation import simulate_ssp
    from fmpy.ssp.ssd import read_ssd

    from cosim.fmi import fmu_io

    exp = experiment(path)
    n = int(cycles if cycles is not None else exp["cycles"])
    t0, h = exp["startTime"], exp["stepSize"]
    fmu_io.loaded_any = True
    return simulate_ssp(str(path), start_time=t0, stop_time=t0 + (n - 0.5) * h, step_size=h,
                        parameter_set=parameter_set(read_ssd(str(path))))


def aligned(result, csv_data) -> Dict[str, Tuple["object", "object"]]:
    """(fmpy.ssp values, our CSV values) per signal, aligned as the module doc explains."""
    import numpy as np

    n = len(result)
    out = {}
    for name in ("CA50", "IMEP"):  # plant outputs of cycle i+1 in row i
        out[name] = (np.asarray(result[f"plant.{name}"], float), np.asarray(csv_data[name][:n], float))
    for name in ("SOI", "FQ"):  # commands computed in step i+1, applied in cycle i+2
        out[name] = (np.asarray(result[f"controller.{name}"][:n - 1], float),
                     np.asarray(csv_data[name][1:n], float))
    return out
