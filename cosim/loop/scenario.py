"""Scenarios (``models/scenarios/*.toml``) and connection maps (TOML).

Scenario file
-------------
::

    name = "fig2"                 # default: the file stem
    description = "..."
    cycles = 100                  # engine cycles to run
    seed = 2018                   # plant parameter `seed` (cyclic variability, noise)
    order = "gauss-seidel"        # optional; the command line's --order wins

    [operating]                   # plant parameters, contract names; applied if the plant has them
    PR = 20.0
    T_in = 333.1
    P_in = 95.0
    N_e = 1000.0                  # rpm; one cycle lasts h = 120 / N_e s

    [targets]                     # piecewise-constant: [[from_cycle, value], ...], first from cycle 1
    CA50 = [[1, 8.0], [26, 4.0]]
    IMEP = [[1, 650.0]]

    [plant]                       # plant parameters; a key the plant lacks: warning, not applied
    cv_CA50 = 2.0

    [controller]                  # controller parameters; likewise (run --strict: an error)
    FQ_min = 19.0

Connection map
--------------
Maps the interface contract's names (:mod:`cosim.loop.contract`) to a
third-party FMU's variable names, with an optional linear conversion::

    [plant]
    CA50 = "ca50_deg"                               # plain rename
    IMEP = { name = "imep_bar", scale = 100.0 }     # IMEP [kPa] = 100 * imep_bar
    P_soc = { name = "p_soc", unit = "bar" }        # the FMU declares no unit: bar, converted by meaning
    FQ   = { name = "fuel", scale = 1.0, offset = 0.0 }

    [controller]
    SOI = "soi_cmd"

For every entry, ``contract value = scale * FMU value + offset`` (outputs
are converted this way; inputs and parameters the other way round). Names
not in the map are the contract's names. A plain rename converts units by
meaning (:mod:`cosim.fmi.units`: ``deg`` for ``CAD`` as is, ``bar`` for ``kPa``
x100); a ``unit`` written in the map declares the unit of a variable the FMU
leaves without one (converted by meaning likewise); a ``scale`` or ``offset``
written in the map overrides both, unchecked. A key that is not a contract
name only renames a scenario or ``--set`` parameter of that name (a warning).
"""
from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Mapping, Optional, Tuple

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

SCENARIO_DIR = Path("models") / "scenarios"
#: the checkout's scenarios, used when the working folder has none
_REPO_SCENARIOS = Path(__file__).resolve().parents[2] / "models" / "scenarios"


def _scenario_dir() -> Path:
    return SCENARIO_DIR if SCENARIO_DIR.is_dir() or not _REPO_SCENARIOS.is_dir() else _REPO_SCENARIOS
TARGET_NAMES = ("CA50", "IMEP")
_KEYS = {"name", "description", "cycles", "seed", "order", "operating", "targets", "plant", "controller"}


class ScenarioError(ValueError):
    """An unusable scenario or map file (one line, names the file)."""


def _names(keys) -> str:
    """Keys of a file for a one-line message (a key with a line break or other control shown quoted)."""
    return ", ".join(k if k.isprintable() else repr(k) for k in sorted(keys))


def _load_toml(path: Path) -> dict:
    if not path.is_file():
        raise ScenarioError(f"{path}: no such file")
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: not valid TOML: {exc}") from None


@dataclass
class Scenario:
    name: str
    cycles: int
    targets: Dict[str, List[Tuple[int, float]]]
    description: str = ""
    seed: Optional[int] = None
    order: Optional[str] = None
    operating: Dict[str, object] = field(default_factory=dict)
    plant: Dict[str, object] = field(default_factory=dict)
    controller: Dict[str, object] = field(default_factory=dict)
    path: Optional[Path] = None

    def target(self, name: str, k: int) -> float:
        """Target ``name`` for cycle ``k`` (1-based); the last segment holds beyond the end."""
        value = self.targets[name][0][1]
        for start, v in self.targets[name]:
            if start > k:
                break
            value = v
        return float(value)

    def target_table(self, cycles: Optional[int] = None) -> Dict[str, List[float]]:
        """Targets for cycles 1..cycles+1 (index 0 = cycle 1; one more for the controller's look-ahead)."""
        n = (cycles or self.cycles) + 1
        return {name: [self.target(name, k) for k in range(1, n + 1)] for name in self.targets}


def find_scenario(name_or_path) -> Path:
    """A scenario file: a path, or a name in models/scenarios/."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.is_file():
        return p
    folder = _scenario_dir()
    candidate = folder / f"{name_or_path}.toml"
    if candidate.is_file():
        return candidate
    known = ", ".join(sorted(x.stem for x in folder.glob("*.toml"))) or "none"
    raise ScenarioError(f"no scenario {name_or_path!r} (known in {folder}: {known})")


def list_scenarios() -> List[Path]:
    return sorted(_scenario_dir().glob("*.toml"))


def load_scenario(name_or_path) -> Scenario:
    path = find_scenario(name_or_path)
    data = _load_toml(path)
    unknown = set(data) - _KEYS
    if unknown:
        raise ScenarioError(f"{path}: unknown key(s) {_names(unknown)}; known: {', '.join(sorted(_KEYS))}")
    cycles = data.get("cycles")
    if isinstance(cycles, bool) or not isinstance(cycles, int) or cycles < 1:
        raise ScenarioError(f"{path}: cycles = {cycles!r}: must be an integer >= 1")
    targets = {}
    raw = data.get("targets", {})
    if not isinstance(raw, dict):
        raise ScenarioError(f"{path}: targets = {raw!r}: must be a table [targets] of NAME = [[from_cycle, value], ...]")
    for name in TARGET_NAMES:
        if name not in raw:
            raise ScenarioError(f"{path}: [targets] needs {name} = [[from_cycle, value], ...]")
        segs = []
        try:
            for start, value in raw[name]:
                if isinstance(start, bool) or not isinstance(start, int) or not math.isfinite(float(value)):
                    raise ValueError
                segs.append((int(start), float(value)))
        except (TypeError, ValueError):
            raise ScenarioError(f"{path}: targets.{name} = {raw[name]!r}: must be [[from_cycle, value], ...] "
                                "with integer cycles and finite values") from None
        starts = [s for s, _ in segs]
        if not segs or starts[0] != 1 or starts != sorted(set(starts)):
            raise ScenarioError(f"{path}: targets.{name}: the first segment must start at cycle 1 and "
                                "the start cycles must increase")
        targets[name] = segs
    extra = set(raw) - set(TARGET_NAMES)
    if extra:
        raise ScenarioError(f"{path}: unknown target(s) {_names(extra)}; known: {', '.join(TARGET_NAMES)}")
    seed = data.get("seed")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
        raise ScenarioError(f"{path}: seed = {seed!r}: must be an integer >= 0")
    for section in ("operating", "plant", "controller"):
        if not isinstance(data.get(section, {}), dict):
            raise ScenarioError(f"{path}: [{section}] must be a table of NAME = value")
    return Scenario(name=str(data.get("name", path.stem)), cycles=cycles, targets=targets,
                    description=str(data.get("description", "")).strip(), seed=seed, order=data.get("order"),
                    operating=dict(data.get("operating", {})), plant=dict(data.get("plant", {})),
                    controller=dict(data.get("controller", {})), path=path)


# -- connection map --------------------------------------------------------------
@dataclass(frozen=True)
class Link:
    """Contract name -> FMU variable, ``contract = scale * fmu + offset``."""

    name: str
    scale: float = 1.0
    offset: float = 0.0
    #: True if the map writes scale or offset (it then overrides the unit conversion, unchecked); None:
    #: explicit iff not the identity (links built in code)
    explicit: Optional[bool] = field(default=None, compare=False)
    #: the unit the map declares for a variable the FMU leaves without one (converted by meaning)
    unit: Optional[str] = None

    @property
    def identity(self) -> bool:
        return self.scale == 1.0 and self.offset == 0.0

    def to_contract(self, value):
        return value if self.identity else self.scale * float(value) + self.offset

    def to_fmu(self, value):
        return value if self.identity else (float(value) - self.offset) / self.scale


ConnectionMap = Dict[str, Dict[str, Link]]  # role ("plant"/"controller") -> contract name -> Link


def load_map(path) -> ConnectionMap:
    path = Path(path)
    data = _load_toml(path)
    unknown = set(data) - {"plant", "controller"}
    if unknown:
        raise ScenarioError(f"{path}: unknown table(s) {_names(unknown)}; use [plant] and [controller]")
    out: ConnectionMap = {}
    for role, table in data.items():
        if not isinstance(table, dict):
            raise ScenarioError(f"{path}: {role} = {table!r}: must be a table [{role}] of contract name = FMU name")
        links = {}
        for contract_name, spec in table.items():
            where = f"{path}: {role}.{_names([contract_name])}"
            if isinstance(spec, str):
                links[contract_name] = Link(spec)
                continue
            if not isinstance(spec, dict) or "name" not in spec or set(spec) - {"name", "scale", "offset", "unit"}:
                raise ScenarioError(f"{where} = {spec!r}: must be a variable name or "
                                    "{ name = \"...\", scale = 1.0, offset = 0.0 } or { name = \"...\", unit = \"...\" }")
            unit = spec.get("unit")
            if unit is not None and not (isinstance(unit, str) and unit.strip()):
                raise ScenarioError(f"{where}: unit = {unit!r}: must be a unit name, e.g. \"bar\"")
            try:
                scale, offset = float(spec.get("scale", 1.0)), float(spec.get("offset", 0.0))
            except (TypeError, ValueError):
                raise ScenarioError(f"{where}: scale and offset must be numbers") from None
            if not (math.isfinite(scale) and math.isfinite(offset)) or scale == 0.0:
                raise ScenarioError(f"{where}: scale must be finite and non-zero, "
                                    "offset finite")
            links[contract_name] = Link(str(spec["name"]), scale, offset, explicit=bool({"scale", "offset"} & set(spec)),
                                        unit=unit)
        out[role] = links
    return out


def parse_override(item: str) -> Tuple[str, str, str]:
    """``"plant.cv_CA50=2"`` -> ("plant", "cv_CA50", "2"); ScenarioError naming the NAME=VALUE syntax."""
    target, sep, value = item.partition("=")
    role, dot, name = target.strip().partition(".")
    if not sep or not dot or role not in ("plant", "controller") or not name:
        hint = f" (one word: {item.strip()}=VALUE, no space before the value)" if not sep and dot else ""
        raise ScenarioError(f"--set {item!r}: expected plant.NAME=VALUE or controller.NAME=VALUE{hint}")
    return role, name, value.strip()


def parse_overrides(items) -> Dict[str, Dict[str, str]]:
    """``["plant.cv_CA50=2", ...]`` -> {"plant": {"cv_CA50": "2"}} (values converted by the FMU's type)."""
    out: Dict[str, Dict[str, str]] = {"plant": {}, "controller": {}}
    for item in items or ():
        role, name, value = parse_override(item)
        out[role][name] = value
    return out


def merge(*dicts: Mapping[str, object]) -> Dict[str, object]:
    out: Dict[str, object] = {}
    for d in dicts:
        out.update(d)
    return out


DEFAULT_N_E = 1000.0  # rpm, if neither the plant nor the scenario gives an engine speed


def engine_speed(given: Optional[float], fmu_start: Optional[float], scenario: Optional["Scenario"] = None) -> float:
    """N_e [rpm] of the cycle clock (one cycle = 120/N_e s).

    The plant parameter set for the run, else the plant FMU's start value, else
    the scenario's ``[operating] N_e``, else 1000 rpm; ValueError unless > 0.
    """
    operating = scenario.operating.get("N_e") if scenario is not None else None
    for value in (given, fmu_start, operating, DEFAULT_N_E):
        if value is not None:
            break
    try:
        n_e = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"N_e = {value!r} rpm: must be a number") from None
    if not (math.isfinite(n_e) and n_e > 0):
        raise ValueError(f"N_e = {n_e!r} rpm: must be a finite number > 0")
    return n_e


def controller_values(scenario: "Scenario", overrides: Mapping[str, Mapping[str, object]], controller_has_n_e: bool,
                      n_e: float, *, controller_has_delay: bool = False, loop_delay: int = 1) -> Dict[str, object]:
    """The scenario's controller parameters that no override replaces (so that a
    parameter fixed at build is checked against the value the run asks for),
    completed where neither the scenario nor an override sets them: ``N_e`` =
    the plant's (one cycle clock for both FMUs) and ``delay_cycles`` = the
    master's loop delay in cycles (1 for Gauss-Seidel, 2 for Jacobi), for a
    controller that has those parameters."""
    given = overrides.get("controller", {})
    values = {k: v for k, v in scenario.controller.items() if k not in given}
    if controller_has_n_e and "N_e" not in values and "N_e" not in given:
        values["N_e"] = n_e
    if controller_has_delay and "delay_cycles" not in values and "delay_cycles" not in given:
        values["delay_cycles"] = int(loop_delay)
    return values
