"""Interface contracts of an engine FMU and a controller FMU (FMI level only).

A third-party FMU (FMI 2.0 or 3.0 co-simulation) fulfils a contract if it
has these variables (under these names or through a connection map) with this
causality, variability, type family and a unit of the same meaning
(:mod:`cosim.fmi.units`: ``deg`` for ``CAD``, ``bar`` for ``kPa`` x100, ...). A parameter may be
fixed when the FMU was built (:func:`fixed_at_build`: a constant with its value, as in our native
controllers): it fulfils its port, and setting it is refused. :func:`interface_problems` is the one check: ``rcci-cosim validate``
reports its list, ``run``, ``regress`` and ``export-ssp`` refuse an FMU it
finds a mismatch in (:func:`require_interface`). :func:`check_fmu` is ``validate``'s whole report of one
FMU: fmpy's validation, this contract, the binary and the unit conversions.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Mapping, Optional, Tuple

from cosim.fmi.units import Conversion, UnitError, link_conversion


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
    ("offset_free", "Boolean"), ("N_e", "Real", "rpm"), ("delay_cycles", "Integer"),
    ("preview", "Integer"), ("xi_weight_CA50", "Real"), ("xi_weight_IMEP", "Real"), ("offset_weight_CA50", "Real"),
    ("offset_weight_IMEP", "Real"), ("track_weight_CA50", "Real"), ("track_weight_IMEP", "Real"),
    ("process_std_CA50", "Real", "CAD"), ("process_std_IMEP", "Real", "kPa"), ("meas_std_CA50", "Real", "CAD"),
    ("meas_std_IMEP", "Real", "kPa"), ("dist_std_CA50", "Real", "CAD"), ("dist_std_IMEP", "Real", "kPa"),
    ("move_weight_SOI", "Real"), ("move_weight_FQ", "Real"),
)) + _ports("input", tuple(  # optional reference preview (cosim.loop.plan.PREVIEW_BASES), j = 1 .. 10
    (f"{base}[{j}]", "Real", unit) for base, unit in (("CA50_ref_preview", "CAD"), ("IMEP_ref_preview", "kPa"))
    for j in range(1, 11))) + _ports("parameter", (("steady_map", "Boolean"),))

CONTRACTS: Dict[str, Tuple[Port, ...]] = {"plant": PLANT, "controller": CONTROLLER}


def guess_contract(model_description, cmap: Optional[Mapping[str, Mapping[str, object]]] = None) -> str:
    """'plant' or 'controller', whichever the FMU's inputs resemble more (through the map ``cmap``,
    role -> contract name -> link with ``name``, as :func:`cosim.loop.scenario.load_map` returns)."""
    names = {v.name for v in model_description.modelVariables if v.causality == "input"}
    cmap = cmap or {}

    def fmu_name(role: str, port: str) -> str:
        return getattr(cmap.get(role, {}).get(port), "name", None) or port

    score = {k: len(names & {fmu_name(k, p.name) for p in ports if p.causality == "input"})
             for k, ports in CONTRACTS.items()}
    return max(score, key=score.get)


# -- interface check of a candidate FMU (before any run) ---------------------------
#: what the master cannot run without (the other ports are optional, checked when present)
REQUIRED: Dict[str, Tuple[str, ...]] = {"plant": ("SOI", "FQ", "CA50", "IMEP"),
                                        "controller": ("CA50", "IMEP", "CA50_ref", "IMEP_ref", "SOI", "FQ")}
#: allowed variabilities per causality
VARIABILITY: Dict[str, Tuple[str, ...]] = {"input": ("continuous", "discrete"), "output": ("continuous", "discrete"),
                                           "parameter": ("fixed", "tunable")}
STEP_RTOL = 1e-9  # relative tolerance of a fixed step size against one engine cycle


class InterfaceError(ValueError):
    """A candidate FMU that does not fulfil its contract; ``problems`` lists every mismatch."""

    def __init__(self, role: str, path, problems: List[str]):
        self.role, self.path, self.problems = role, path, list(problems)
        super().__init__(f"{role} FMU {path} does not fulfil the {role} interface contract "
                         f"({len(self.problems)} mismatch(es)):\n" + "\n".join(f"  - {p}" for p in self.problems))


def interface_problems(fmu, contract: str, links: Optional[Dict[str, object]] = None,
                       h: Optional[float] = None) -> List[str]:
    """Every mismatch of a candidate FMU (path or model description) with ``contract``.

    Checks, through the connection map ``links`` (contract name -> object with
    ``name``, ``scale``, ``offset``, as :class:`cosim.loop.scenario.Link`): FMI
    version 2.0 or 3.0, co-simulation support, the step-size capability
    (variable communication step size, or a default-experiment step equal to
    one engine cycle ``h`` [s]), and per port its presence (required ports:
    :data:`REQUIRED`; the contract's other ports are optional but checked when
    present), causality, variability (:data:`VARIABILITY`), type family
    (FMI 3.0 Float64/Float32 are Real, Int32 etc. Integer) and unit by meaning
    (:func:`port_conversion`: a compatible unit is converted, an incompatible
    one is a problem that says what to write into the map). A variable
    without a unit is accepted, taken in the contract's unit
    (:func:`unit_assumptions` lists them); a port mapped with an explicit
    scale or offset is not unit-checked (the map converts). An unreadable
    file raises :class:`cosim.fmi.fmu_io.FMUError` (one line).
    """
    from cosim.fmi.fmu_io import fmi_major, parse_description, type_family

    md = fmu if hasattr(fmu, "modelVariables") else parse_description(fmu)
    links = links or {}
    problems: List[str] = []
    if fmi_major(md) not in ("2", "3"):
        problems.append(f"FMI version {md.fmiVersion}, expected 2.0 or 3.0")
    cs = getattr(md, "coSimulation", None)
    if cs is None:
        problems.append("no co-simulation interface (model exchange only); co-simulation is required")
    if problems:  # the per-port checks below would only list consequences
        return problems
    if not cs.canHandleVariableCommunicationStepSize:
        de = md.defaultExperiment
        step = float(de.stepSize) if de is not None and de.stepSize is not None else None
        need = f"one engine cycle ({h:g} s)" if h else "one engine cycle"
        if step is None:
            problems.append(f"cannot handle a variable communication step size and declares no fixed step; "
                            f"the master steps {need}")
        elif h is not None and abs(step - h) > STEP_RTOL * h:
            problems.append(f"cannot handle a variable communication step size and its fixed step is {step:g} s; "
                            f"the master steps {need}")
    variables = {v.name: v for v in md.modelVariables}
    missing_names = False
    for port in CONTRACTS[contract]:
        link = links.get(port.name)
        fmu_name = getattr(link, "name", None) or port.name
        label = port.name if fmu_name == port.name else f"{port.name} (mapped to {fmu_name!r})"
        v = variables.get(fmu_name)
        if v is None:
            if port.name in REQUIRED[contract] or link is not None:
                problems.append(f"missing {port.causality} {label} ({port.type}"
                                f"{', ' + port.unit if port.unit else ''})")
                missing_names = True
            continue
        if fixed_at_build(v) and port.causality == "parameter":
            pass  # a constant: the parameter's value, fixed when the FMU was built
        elif v.causality != port.causality:
            problems.append(f"{label}: causality {v.causality!r}, expected {port.causality!r}")
        variability = v.variability or ("continuous" if v.type == "Real" else "discrete")
        if v.causality == port.causality and variability not in VARIABILITY[port.causality]:
            problems.append(f"{label}: variability {variability!r}, expected "
                            f"{' or '.join(repr(x) for x in VARIABILITY[port.causality])} for an {port.causality}")
        identity = explicit_conversion(link) is None
        want_type = port.type if identity else "Real"
        if type_family(v.type) != want_type:
            problems.append(f"{label}: type {v.type}, expected {want_type}")
        if want_type == "Real":
            try:
                port_conversion(md, v, port, link)
            except UnitError as exc:
                problems.append(f"{label}: {exc}")
    if missing_names:
        problems.append(f"its variables: {', '.join(sorted(variables))} (use a connection map, --map)")
    return problems


def fixed_at_build(variable) -> bool:
    """A parameter fixed when the FMU was built: a local constant (FMI allows no parameter constant)."""
    return variable.causality == "local" and variable.variability == "constant"


def explicit_conversion(link) -> Optional[Tuple[float, float]]:
    """The map's own ``(scale, offset)`` for a link that gives one (``link.explicit``, else a non-identity link)."""
    if link is None:
        return None
    scale, offset = float(getattr(link, "scale", 1.0)), float(getattr(link, "offset", 0.0))
    explicit = getattr(link, "explicit", None)
    if explicit is None:
        explicit = (scale, offset) != (1.0, 0.0)
    return (scale, offset) if explicit else None


def port_conversion(md, variable, port: Port, link=None) -> Conversion:
    """The conversion ``contract = scale * FMU + offset`` of one port (:func:`cosim.fmi.units.link_conversion`:
    the map's explicit scale/offset, else by unit meaning); :class:`cosim.fmi.units.UnitError` if incompatible."""
    return link_conversion(md, variable, port.unit, port.name, explicit_conversion(link),
                           getattr(link, "unit", None))


def unit_assumptions(conversions: Mapping[str, Conversion], links: Optional[Mapping[str, object]] = None) -> List[str]:
    """One line per port whose FMU variable declares no unit and the map declares none either: the master
    takes it in the contract's unit, unchecked (run ``--strict`` refuses it)."""
    lines = []
    for port, c in conversions.items():
        if c.source == "assumed":
            name = getattr((links or {}).get(port), "name", None) or port
            label = port if name == port else f"{port} (mapped to {name!r})"
            lines.append(f"{label} declares no unit: taken as {c.contract_unit!r}, the contract's unit; if it is "
                         f"another, declare it in the map: {port} = {{ name = \"{name}\", unit = \"...\" }}")
    return lines


def map_key_warnings(contract: str, links: Optional[Mapping[str, object]] = None) -> List[str]:
    """One line per map key that is not a name of ``contract`` (it can only rename a scenario or ``--set``
    parameter of that name)."""
    names = {p.name for p in CONTRACTS[contract]}
    unknown = sorted(set(links or {}) - names)
    return [f"map key {key!r} is not a {contract} contract name (is it misspelt?); it only renames a scenario or "
            f"--set parameter {key!r}; contract names: {', '.join(p.name for p in CONTRACTS[contract] if '[' not in p.name)}"
            for key in unknown]


def conversions(md, contract: str, links: Optional[Mapping[str, object]] = None) -> Dict[str, Conversion]:
    """Contract name -> :class:`cosim.fmi.units.Conversion` for every Real port of ``contract`` the FMU has
    (through ``links``): what the master applies. UnitError for an incompatible unit."""
    variables = {v.name: v for v in md.modelVariables}
    out: Dict[str, Conversion] = {}
    for port in CONTRACTS[contract]:
        link = (links or {}).get(port.name)
        v = variables.get(getattr(link, "name", None) or port.name)
        if v is not None and port.type == "Real":
            out[port.name] = port_conversion(md, v, port, link)
    return out


def require_interface(path, role: str, links=None, h: Optional[float] = None, description=None) -> None:
    """Raise :class:`InterfaceError` listing the mismatches if ``path`` does not fulfil the ``role`` contract,
    :class:`cosim.fmi.fmu_io.FMUError` (one line) if this machine cannot run it (:func:`cosim.fmi.fmu_io.binary_info`).
    ``description``: its model description if already read."""
    from cosim.fmi.fmu_io import binary_info, parse_description

    md = description if description is not None else parse_description(path)
    problems = interface_problems(md, role, links, h)
    if not problems:
        binary_info(path, md)
    if problems:
        raise InterfaceError(role, path, problems)


@dataclass
class FMUCheck:
    """The report of :func:`check_fmu`: the ``contract`` checked, the ``problems`` (each one fails the check)
    and the ``notes`` (lines ``note: ...``, ``warning: ...`` and ``unit conversion: ...``, which do not)."""
    contract: str
    problems: List[str] = field(default_factory=list)
    notes: List[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems


def check_fmu(path, contract: str = "auto", cmap: Optional[Mapping[str, Mapping[str, object]]] = None) -> FMUCheck:
    """fmpy's validation plus the ``contract`` check (``"auto"``: :func:`guess_contract`) of the FMU file ``path``,
    through the connection map ``cmap`` (as :func:`cosim.loop.scenario.load_map` reads it).

    fmpy's "unit not defined" for a unit the master reads by meaning (:func:`cosim.fmi.units.undefined_common_unit`)
    is a note, not a problem. Notes also name a binary compiled from the FMU's sources, each map key that is not
    a contract name (:func:`map_key_warnings`), each unitless mapped variable (:func:`unit_assumptions`) and each
    unit conversion the master applies. An unreadable file raises :class:`cosim.fmi.fmu_io.FMUError`, as does
    an FMU without a binary for this platform that cannot be compiled (exit 2).
    """
    from cosim.fmi.description import fmpy_problems
    from cosim.fmi.fmu_io import binary_info, fmi_major, parse_description
    from cosim.fmi.units import undefined_common_unit

    md = parse_description(path)  # unreadable: FMUError; a wrong FMI version is a problem below
    cmap = cmap or {}
    kind = guess_contract(md, cmap) if contract == "auto" else contract
    links = cmap.get(kind)
    check = FMUCheck(kind)
    for p in fmpy_problems(path):
        common = undefined_common_unit(p)
        if common:
            check.notes.append(f"note: fmpy: {p} (read as the common unit {common!r}, see cosim/fmi/units.py)")
        else:
            check.problems.append(f"fmpy: {p}")
    check.problems += [f"{kind} contract: {p}" for p in interface_problems(md, kind, links)]
    if md.coSimulation is not None and fmi_major(md) in ("2", "3"):
        info = binary_info(path, md)
        if info["compiled_from_sources"]:
            check.notes.append(f"note: no {info['platform']} binary shipped; compiled from its sources/ into "
                               f"{info['cache']}")
    check.notes += [f"warning: {kind} contract: {w}" for w in map_key_warnings(kind, links)]
    if check.ok:
        found = conversions(md, kind, links)
        check.notes += [f"warning: {kind} contract: {w}" for w in unit_assumptions(found, links)]
        check.notes += [conversion_line(port, c) for port, c in found.items() if c.source in ("units", "map")]
    return check


def conversion_line(port: str, c: Conversion) -> str:
    """``unit conversion: IMEP [kPa] = 100 * FMU [bar] (by unit meaning)``."""
    return (f"unit conversion: {port} [{c.contract_unit}] = {c.scale:g} * FMU [{c.fmu_unit}]"
            + (f" + {c.offset:g}" if c.offset else "")
            + f" ({'from the map' if c.source == 'map' else 'by unit meaning'})")
