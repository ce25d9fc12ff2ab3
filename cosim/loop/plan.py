"""The plan of one co-simulation run, resolved once before any FMU is instantiated.

:func:`make_plan` reads the two FMUs' model descriptions (FMI only, no
instance) and resolves everything a run needs from the scenario, the
connection map and the ``--set`` overrides:

* the step order and its loop delay;
* the cycle clock ``h = 120 / N_e`` s (:func:`cosim.loop.scenario.engine_speed` of
  the plant's ``N_e`` as the run sets it, else its start value, else the
  scenario's ``[operating] N_e``, else 1000 rpm; all through the map);
* the typed parameters of each FMU, by FMU variable name, in the order
  operating (where the plant has them) < seed < scenario section < ``--set``;
  the controller's ``N_e`` and ``delay_cycles`` completed where neither the
  scenario nor an override sets them (:func:`cosim.loop.scenario.controller_values`);
* the per-cycle target table and the CSV columns;
* the reference preview: the controller's inputs ``CA50_ref_preview[j]``,
  ``IMEP_ref_preview[j]`` it has (j = 1 .. P, optional in the contract), filled
  each cycle with the targets j cycles after the command's (the last target
  held past the end), and its ``preview`` parameter set to its horizon ``N``
  (at most P) unless the scenario or an override sets it.

The master (:func:`cosim.loop.master.execute`) only executes a plan; the interface
check before a run (:func:`require_interfaces`) and the SSP export use the same
plan, so all of them agree on names, units, parameters and the cycle clock.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Mapping, Optional, Sequence

from cosim.fmi.fmu_io import FMUError, binary_info, convert_value, parse_description, read_description, sha256
from cosim.fmi.units import describe as describe_conversions
from cosim.loop.contract import fixed_at_build
from cosim.loop.scenario import ConnectionMap, Link, Scenario, controller_values, engine_speed, merge

ORDERS = ("gauss-seidel", "jacobi")
#: loop delay in cycles from a measurement to the first command that uses it being applied
DELAY = {"gauss-seidel": 1, "jacobi": 2}

PLANT_INPUTS = ("SOI", "FQ")
PLANT_OUTPUTS = ("CA50", "IMEP")
PLANT_OPTIONAL = ("T_soc", "P_soc", "SOC")
CTRL_INPUTS = ("CA50", "IMEP", "CA50_ref", "IMEP_ref")
CTRL_OUTPUTS = ("SOI", "FQ")
CTRL_ADMISSIBLE = ("CA50_adm", "IMEP_adm")
CTRL_ESTIMATES = ("T_soc_est", "P_soc_est")
#: the controller's optional preview inputs: ``<base>[j]``, j = 1 .. MAX_PREVIEW, one base per target
PREVIEW_BASES = ("CA50_ref_preview", "IMEP_ref_preview")
MAX_PREVIEW = 10
BOUND_NAMES = ("SOI_min", "SOI_max", "FQ_min", "FQ_max", "CA50_min", "CA50_max", "IMEP_min", "IMEP_max")


class SidePlan:
    """One FMU of the loop as its model description shows it, with its map links (contract name -> Link)."""

    def __init__(self, role: str, path, links: Optional[Mapping[str, Link]] = None, description=None):
        self.role, self.path = role, Path(path)
        self.links = dict(links or {})
        self.description = description if description is not None else read_description(self.path)
        self.variables = {v.name: v for v in self.description.modelVariables}
        self.model_name = self.description.modelName
        #: how the tools chose this FMU, JSON-ready (our native controller's variant), recorded as given
        self.variant: Optional[Dict[str, object]] = None
        missing = sorted({link.name for link in self.links.values()} - set(self.variables))
        if missing:
            raise FMUError(f"{role} FMU {self.path}: the connection map names variable(s) {', '.join(missing)} "
                           f"it does not have; its variables: {', '.join(sorted(self.variables))}")
        #: contract port -> :class:`cosim.fmi.units.Conversion` (the one unit check, cosim.loop.contract.port_conversion)
        self.conversions, self.unit_errors = {}, {}
        self._effective: Dict[str, Link] = {}
        self._resolve_units()
        from cosim.loop import contract

        where = f"{role} FMU {self.path.name}"
        #: ports whose variable has no unit, taken in the contract's (run --strict: an error)
        self.unit_assumptions = [f"{where}: {line}" for line in contract.unit_assumptions(self.conversions, self.links)]
        #: one line per unit assumption and per map key that is not a contract name (for the user)
        self.warnings = [f"warning: {line}" for line in self.unit_assumptions] + [
            f"warning: {where}: {line}" for line in contract.map_key_warnings(role, self.links)]

    def _resolve_units(self) -> None:
        from cosim.loop import contract
        from cosim.fmi.units import UnitError

        for port in contract.CONTRACTS[self.role]:
            link = self.links.get(port.name)
            v = self.variables.get(link.name if link is not None else port.name)
            if v is None or port.type != "Real":
                continue
            try:
                c = contract.port_conversion(self.description, v, port, link)
            except UnitError as exc:
                self.unit_errors[port.name] = f"{self.role} FMU {self.path}: {port.name}: {exc}"
                continue
            self.conversions[port.name] = c
            if c.source != "identity":
                self._effective[port.name] = Link(v.name, c.scale, c.offset, explicit=True)

    def link(self, name: str) -> Link:
        """The FMU variable of contract name ``name`` with its conversion (the map's, else by unit meaning);
        FMUError for a port whose unit cannot be converted."""
        if name in self.unit_errors:
            raise FMUError(self.unit_errors[name])
        found = self._effective.get(name)
        if found is not None:
            return found
        return self.links.get(name, Link(name))

    def has(self, name: str) -> bool:
        return self.link(name).name in self.variables

    def require(self, names: Sequence[str], causality: str) -> None:
        for name in names:
            link = self.link(name)
            v = self.variables.get(link.name)
            if v is None:
                via = f" (mapped to {link.name!r})" if link.name != name else ""
                raise FMUError(f"{self.role} FMU {self.path}: has no {causality} {name!r}{via}; its variables: "
                               f"{', '.join(sorted(self.variables))} (use a connection map, --map)")
            if v.causality != causality:
                raise FMUError(f"{self.role} FMU {self.path}: {link.name!r} has causality {v.causality!r}, "
                               f"the master needs an {causality} for {name!r}")

    def parameters(self, values: Mapping[str, object], strict: bool = True,
                   skipped: Optional[List[str]] = None) -> Dict[str, object]:
        """Contract/FMU names -> FMU names with typed values in FMU units; unknown names raise
        (``strict``) or are dropped (and appended to ``skipped`` if given)."""
        out: Dict[str, object] = {}
        for name, value in values.items():
            link = self.link(name)
            v = self.variables.get(link.name)
            if v is None:
                if strict:
                    raise FMUError(f"{self.role} FMU {self.path.name}: has no variable {link.name!r}; its "
                                   f"variables: {', '.join(sorted(self.variables))}")
                if skipped is not None:
                    skipped.append(name)
                continue
            if v.causality not in ("parameter", "input") and not fixed_at_build(v):
                raise FMUError(f"{self.role} FMU {self.path}: {link.name!r} is an {v.causality}, not a parameter")
            if not link.identity:
                try:
                    value = link.to_fmu(value)
                except (TypeError, ValueError):
                    raise FMUError(f"{self.role}: {name} = {value!r}: a mapped parameter needs a number") from None
            typed = convert_value(self.kind(link.name), value, link.name, f"{self.role} FMU {self.path.name}")
            if fixed_at_build(v):
                self._check_constant(v, typed)
                continue  # its own value: nothing to set
            out[link.name] = typed
        return out

    def fixed_parameters(self) -> Dict[str, object]:
        """FMU name -> value of the parameter ports this FMU fixed when it was built (local constants,
        :func:`cosim.loop.contract.fixed_at_build`), their start values from the modelDescription, typed."""
        from cosim.loop import contract

        out: Dict[str, object] = {}
        for port in contract.CONTRACTS[self.role]:
            name = self.links.get(port.name, Link(port.name)).name
            v = self.variables.get(name)
            if port.causality == "parameter" and v is not None and fixed_at_build(v) and v.start is not None:
                out[name] = convert_value(self.kind(name), v.start, name, f"{self.role} FMU {self.path.name}")
        return out

    def _check_constant(self, v, value) -> None:
        """A parameter fixed at build takes only its own value; FMUError naming how to get another."""
        own = convert_value(self.kind(v.name), v.start, v.name, f"{self.role} FMU {self.path.name}")
        if value != own:
            text = ("true" if value else "false") if isinstance(value, bool) else str(value)
            raise FMUError(f"{self.role} FMU {self.path.name}: {v.name} = {text}: {v.name} is fixed in this FMU (a "
                           f"constant, {v.start}, set when it was built); build one with that value (our native "
                           f"controllers: rcci-cosim build --native --set {self.role}.{v.name}={text}) or use an FMU "
                           "that takes it as a parameter")

    def kind(self, fmu_name: str) -> str:
        """FMI type of an FMU variable (Enumeration as Integer)."""
        t = self.variables[fmu_name].type
        return "Integer" if t == "Enumeration" else t

    def start(self, name: str):
        v = self.variables.get(self.link(name).name)
        return None if v is None or v.start is None else v.start

    def contract_value(self, name: str, fmu_value) -> Optional[float]:
        """An FMU value of contract port ``name`` in contract units (None stays None)."""
        return None if fmu_value is None else self.link(name).to_contract(float(fmu_value))

    def describe(self) -> dict:
        md = self.description
        return {"path": str(self.path), "sha256": sha256(self.path), "guid": md.guid, "modelName": md.modelName,
                "generationTool": md.generationTool, "fmiVersion": md.fmiVersion,
                "map": map_record(self.links), "unit_conversions": describe_conversions(self.conversions),
                "binary": binary_info(self.path, md), **({"variant": self.variant} if self.variant else {})}


def map_record(links: Mapping[str, Link]) -> Dict[str, dict]:
    """The map's links, JSON-ready (for the run metadata and the identified model)."""
    return {k: {"name": v.name, "scale": v.scale, "offset": v.offset, **({"unit": v.unit} if v.unit else {})}
            for k, v in links.items()}


@dataclass
class RunPlan:
    """Everything the master executes (see the module doc); values are in FMU names and types."""

    scenario: Scenario
    plant: SidePlan
    controller: SidePlan
    order: str
    cycles: int
    t0: float
    n_e: float  # rpm
    h: float  # s, one engine cycle
    plant_parameters: Dict[str, object]
    controller_parameters: Dict[str, object]
    operating_not_applied: List[str]
    targets: Dict[str, List[float]]  # contract target name -> values of cycles 1 .. cycles + 1
    #: scenario [plant]/[controller] keys the FMU lacks (skipped; make_plan(strict=True) raises instead)
    not_applied: Dict[str, List[str]] = field(default_factory=dict)
    plant_optional: List[str] = field(default_factory=list)  # optional plant outputs the plant has
    admissible: List[str] = field(default_factory=list)  # CA50_adm/IMEP_adm the controller has
    estimates: List[str] = field(default_factory=list)  # T_soc_est/P_soc_est the controller has
    bounds: List[str] = field(default_factory=list)  # bound parameters the controller has
    has_status: bool = False
    has_solve_time: bool = False
    has_misfire: bool = False
    preview_cycles: int = 0  # P: preview inputs j = 1 .. P the controller has (for both targets)

    @property
    def preview_inputs(self) -> List[str]:
        """Contract names of the preview inputs the master writes each cycle: CA50's, then IMEP's."""
        return [f"{base}[{j}]" for base in PREVIEW_BASES for j in range(1, self.preview_cycles + 1)]

    @property
    def loop_delay(self) -> int:
        return DELAY[self.order]

    @property
    def warnings(self) -> List[str]:
        """One line per scenario key not applied (for the user; also in the run metadata)."""
        from cosim.loop.contract import PLANT

        sides = {"plant": self.plant, "controller": self.controller}
        known = [p.name for p in PLANT if p.causality == "parameter" and p.name != "seed"]
        where = f"warning: scenario {self.scenario.path or self.scenario.name}"
        unknown = [f"{where}: [operating] {key} is not an operating parameter of the plant contract ("
                   f"{', '.join(known)}) and the plant has no such variable: not applied"
                   for key in self.scenario.operating if key not in known and key in self.operating_not_applied]
        return self.plant.warnings + self.controller.warnings + unknown + [f"warning: scenario {self.scenario.name}: [{role}] {key} not applied: {role} FMU "
                f"{sides[role].path.name} ({sides[role].model_name}) has no such variable (--strict: an error)"
                for role, keys in self.not_applied.items() for key in keys]

    @property
    def columns(self) -> List[str]:
        """CSV columns after ``time``: one row per cycle (see :mod:`cosim.loop.master`)."""
        return (["cycle", "CA50_ref", "IMEP_ref"] + self.admissible + ["CA50", "IMEP", "SOI", "FQ"] + self.estimates
                + self.plant_optional + (["status"] if self.has_status else [])
                + (["misfire"] if self.has_misfire else []))

    @property
    def controller_outputs(self) -> List[str]:
        """What the master reads from the controller each cycle, in this order (the Real outputs first, so
        that one FMI get per type fills the list: :meth:`cosim.fmi.fmu_io.FMUInstance.reader`)."""
        return (list(CTRL_OUTPUTS) + self.admissible + self.estimates
                + (["solve_time"] if self.has_solve_time else []) + (["status"] if self.has_status else []))

    @property
    def plant_outputs(self) -> List[str]:
        """What the master reads from the plant each cycle, in this order."""
        return list(PLANT_OUTPUTS) + self.plant_optional + (["misfire"] if self.has_misfire else [])


def make_plan(plant_path, controller_path, scenario: Scenario, *, order: Optional[str] = None,
              cmap: Optional[ConnectionMap] = None, overrides: Optional[Mapping[str, Mapping[str, object]]] = None,
              cycles: Optional[int] = None, t0: float = 0.0, strict: bool = False,
              preview: Optional[int] = None, controller_variant: Optional[Mapping[str, object]] = None) -> RunPlan:
    """Resolve one run (see the module doc); FMUError/ValueError for unusable input.

    A scenario ``[plant]``/``[controller]`` key the FMU lacks (a third-party
    FMU without our ``FQ_min``, say) is skipped and listed in
    ``RunPlan.not_applied`` (:attr:`RunPlan.warnings`); ``strict`` makes it
    an FMUError (exit 2). ``--set`` names are always strict.

    ``preview`` (``--preview K``) sets the controller's ``preview`` parameter, before the scenario's
    and ``--set``'s (both at once is an error); the controller must have it. ``controller_variant``: how the
    tools chose the controller FMU (:class:`cosim.tools.build.ControllerFMU`), recorded in the metadata."""
    where = "step order " if order else f"{scenario.path or scenario.name}: order = "  # the scenario file's
    order = order or scenario.order or "gauss-seidel"
    if order not in ORDERS:
        raise ValueError(f"{where}{order!r}: use one of {', '.join(ORDERS)}")
    n_cycles = int(cycles if cycles is not None else scenario.cycles)
    if n_cycles < 1:
        raise ValueError(f"cycles = {n_cycles}: must be >= 1")
    cmap = cmap or {}
    overrides = overrides or {}
    plant = SidePlan("plant", plant_path, cmap.get("plant", {}))
    ctrl = SidePlan("controller", controller_path, cmap.get("controller", {}))
    ctrl.variant = dict(controller_variant) if controller_variant else None
    plant.require(PLANT_INPUTS, "input")
    plant.require(PLANT_OUTPUTS, "output")
    ctrl.require(CTRL_INPUTS, "input")
    ctrl.require(CTRL_OUTPUTS, "output")

    not_applied: Dict[str, List[str]] = {"plant": [], "controller": []}
    p_params, ignored = _plant_parameters(plant, scenario, overrides, strict, not_applied["plant"])
    n_e = plant_engine_speed(plant, p_params, scenario)
    c_values = controller_values(scenario, overrides, ctrl.has("N_e"), n_e,
                                 controller_has_delay=ctrl.has("delay_cycles"), loop_delay=DELAY[order])
    c_params = merge(ctrl.parameters(c_values, strict, not_applied["controller"]),
                     ctrl.parameters(overrides.get("controller", {})))
    h = 120.0 / n_e
    for side in (plant, ctrl):
        if side.unit_errors:
            raise FMUError(next(iter(side.unit_errors.values())))
        require_side(side, h)
        if strict and side.unit_assumptions:
            raise FMUError(f"{side.unit_assumptions[0]} (--strict: declare the unit in the FMU or the map)")
    n_preview = _preview_cycles(ctrl)
    name = ctrl.link("preview").name
    if preview is not None:
        if not ctrl.has("preview"):
            raise FMUError(f"controller FMU {ctrl.path.name}: --preview {preview}: it has no parameter 'preview'")
        if "preview" in overrides.get("controller", {}):
            raise ValueError("--preview and --set controller.preview both given: use one")
        c_params[name] = convert_value(ctrl.kind(name), preview, name, f"controller FMU {ctrl.path.name}")
    elif n_preview and ctrl.has("preview") and name not in c_params:
        horizon = c_params.get(ctrl.link("N").name, ctrl.start("N")) if ctrl.has("N") else None
        value = n_preview if horizon is None else min(int(horizon), n_preview)
        c_params[name] = convert_value(ctrl.kind(name), value, name, f"controller FMU {ctrl.path.name}")
    return RunPlan(
        scenario=scenario, plant=plant, controller=ctrl, order=order, cycles=n_cycles, t0=float(t0), n_e=n_e,
        h=h, plant_parameters=p_params, controller_parameters=c_params, operating_not_applied=ignored,
        targets=scenario.target_table(n_cycles + n_preview), preview_cycles=n_preview,
        not_applied={k: v for k, v in not_applied.items() if v},
        plant_optional=[n for n in PLANT_OPTIONAL if plant.has(n)],
        admissible=[n for n in CTRL_ADMISSIBLE if ctrl.has(n)],
        estimates=[n for n in CTRL_ESTIMATES if ctrl.has(n)],
        bounds=[n for n in BOUND_NAMES if ctrl.has(n)],
        has_status=ctrl.has("status"), has_solve_time=ctrl.has("solve_time"), has_misfire=plant.has("misfire"))


def _preview_cycles(ctrl: SidePlan) -> int:
    """P: the largest j such that the controller has both targets' preview inputs 1 .. j (0: none)."""
    p = 0
    while p < MAX_PREVIEW and all(ctrl.has(f"{base}[{p + 1}]") for base in PREVIEW_BASES):
        p += 1
    return p


def cycle_seconds(plant_path, scenario: Scenario, overrides=None, links: Optional[Mapping[str, Link]] = None) -> float:
    """One engine cycle [s] as :func:`make_plan` resolves it, from the plant alone (no controller needed).

    ValueError unless the speed is finite and > 0; FMUError for a value the plant cannot take.
    """
    plant = SidePlan("plant", plant_path, links, description=parse_description(plant_path))
    p_params, _ = _plant_parameters(plant, scenario, overrides or {}, strict=False, set_strict=False)
    return 120.0 / plant_engine_speed(plant, p_params, scenario)


def _plant_parameters(plant: SidePlan, scenario: Scenario, overrides, strict: bool,
                      skipped: Optional[List[str]] = None, set_strict: bool = True):
    """The plant's typed parameters: operating (where the plant has them) < seed < [plant] < --set;
    returns (parameters, operating names not applied). ``strict``: unknown [plant] names raise (else they
    go to ``skipped``); ``set_strict``: unknown --set names raise (else they are dropped)."""
    seed = {"seed": scenario.seed} if scenario.seed is not None else {}
    ignored = sorted(n for n in merge(scenario.operating, seed) if not plant.has(n))
    params = merge(plant.parameters(merge(scenario.operating, seed), strict=False),
                   plant.parameters(scenario.plant, strict, skipped),
                   plant.parameters(overrides.get("plant", {}), set_strict))
    return params, ignored


def plant_engine_speed(plant: SidePlan, params: Mapping[str, object], scenario: Scenario) -> float:
    """N_e [rpm] of the cycle clock (:func:`cosim.loop.scenario.engine_speed`), through the plant's map link."""
    given = params.get(plant.link("N_e").name)
    start = plant.start("N_e") if plant.has("N_e") else None
    return engine_speed(plant.contract_value("N_e", given), plant.contract_value("N_e", start), scenario)


def require_side(side: SidePlan, h: float) -> None:
    """:func:`cosim.loop.contract.require_interface` of one side of a plan, on the description it has read."""
    from cosim.loop import contract

    contract.require_interface(side.path, side.role, side.links, h, description=side.description)


def require_interfaces(plant_path, controller_paths: Sequence, scenario: Scenario, cmap: Optional[ConnectionMap] = None,
                       overrides=None) -> None:
    """Refuse (:class:`cosim.loop.contract.InterfaceError`, exit 2) a plant or controller that does not fulfil its
    contract, with the engine cycle the master will step (:func:`cycle_seconds`)."""
    from cosim.loop import contract

    cmap = cmap or {}
    h = cycle_seconds(plant_path, scenario, overrides, cmap.get("plant"))
    contract.require_interface(plant_path, "plant", cmap.get("plant"), h)
    for controller in dict.fromkeys(Path(c) for c in controller_paths):
        contract.require_interface(controller, "controller", cmap.get("controller"), h)
