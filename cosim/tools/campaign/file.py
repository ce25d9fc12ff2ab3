"""The campaign file: its schema and :func:`load_campaign`."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional

ROLES = ("plant", "controller")
_KEYS = {"name", "scenarios", "controllers", "plant", "seeds", "order", "cycles", "map", "set", "grid"}


class CampaignError(ValueError):
    """An unusable campaign file (one line, names the file; exit 2)."""


# -- the campaign file ----------------------------------------------------------------
@dataclass
class Campaign:
    name: str
    path: Path
    scenarios: List[str]
    controllers: List[str]
    plant: Optional[str] = None
    seeds: List[int] = field(default_factory=list)
    order: Optional[str] = None
    cycles: Optional[int] = None
    map: Optional[str] = None
    set: Dict[str, str] = field(default_factory=dict)          # "role.NAME" -> --set value
    grid: Dict[str, List[str]] = field(default_factory=dict)   # "role.NAME" -> --set values


def _set_value(value, where: str) -> str:
    """A TOML value as the text ``run --set`` takes (the master converts it by the FMU's type)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise CampaignError(f"{where} = {value!r}: must be finite")
        return repr(value)
    if isinstance(value, str):
        return value
    raise CampaignError(f"{where} = {value!r}: must be a number, a Boolean or a string")


def _param_key(key: str, where: str) -> str:
    role, dot, name = key.partition(".")
    if not dot or role not in ROLES or not name.strip():
        raise CampaignError(f"{where} key {key!r}: expected plant.NAME or controller.NAME")
    if key == "plant.seed":
        raise CampaignError(f"{where} key 'plant.seed': the campaign's `seeds` set the plant's seed")
    return key


def load_campaign(path) -> Campaign:
    """Parse and check a campaign file; CampaignError (one line) if it is unusable."""
    from cosim.loop.scenario import ScenarioError, _load_toml

    path = Path(path)
    try:
        data = _load_toml(path)
    except ScenarioError as exc:
        raise CampaignError(str(exc)) from None
    unknown = sorted(set(data) - _KEYS)
    if unknown:
        raise CampaignError(f"{path}: unknown key(s) {', '.join(unknown)}; known: {', '.join(sorted(_KEYS))}")

    def strings(key: str, required: bool = True) -> List[str]:
        v = data.get(key)
        if v is None and not required:
            return []
        if not isinstance(v, list) or not v or not all(isinstance(x, str) and x for x in v):
            raise CampaignError(f"{path}: {key} = {v!r}: must be a non-empty list of names or paths")
        if len(set(v)) != len(v):
            raise CampaignError(f"{path}: {key}: {v!r} names one entry twice")
        return list(v)

    name = data.get("name", path.stem)
    if not isinstance(name, str) or not name.strip() or "/" in name:
        raise CampaignError(f"{path}: name = {name!r}: must be a non-empty string without '/'")
    camp = Campaign(name=name.strip(), path=path, scenarios=strings("scenarios"), controllers=strings("controllers"))
    for key in ("plant", "map", "order"):
        v = data.get(key)
        if v is not None and (not isinstance(v, str) or not v):
            raise CampaignError(f"{path}: {key} = {v!r}: must be a string")
    camp.plant, camp.map, camp.order = data.get("plant"), data.get("map"), data.get("order")
    if camp.order is not None and camp.order not in ("gauss-seidel", "jacobi"):
        raise CampaignError(f"{path}: order = {camp.order!r}: use gauss-seidel or jacobi")
    cycles = data.get("cycles")
    if cycles is not None and (isinstance(cycles, bool) or not isinstance(cycles, int) or cycles < 1):
        raise CampaignError(f"{path}: cycles = {cycles!r}: must be an integer >= 1")
    camp.cycles = cycles

    seeds = data.get("seeds")
    if isinstance(seeds, dict):
        if set(seeds) != {"from", "count"} or not all(
                isinstance(seeds[k], int) and not isinstance(seeds[k], bool) for k in ("from", "count")) \
                or seeds["from"] < 0 or seeds["count"] < 1:
            raise CampaignError(f"{path}: seeds = {seeds!r}: expected {{ from = S >= 0, count = N >= 1 }}")
        camp.seeds = list(range(seeds["from"], seeds["from"] + seeds["count"]))
    elif isinstance(seeds, list) and seeds and all(isinstance(s, int) and not isinstance(s, bool) and s >= 0
                                                   for s in seeds):
        if len(set(seeds)) != len(seeds):
            raise CampaignError(f"{path}: seeds: {seeds!r} names one seed twice")
        camp.seeds = list(seeds)
    else:
        raise CampaignError(f"{path}: seeds = {seeds!r}: expected a list of integers >= 0 "
                            "or {{ from = S, count = N }}")

    fixed = data.get("set", {})
    if not isinstance(fixed, dict):
        raise CampaignError(f"{path}: [set] must be a table of \"plant.NAME\" = value")
    for key, value in fixed.items():
        camp.set[_param_key(key, f"{path}: [set]")] = _set_value(value, f"{path}: [set] {key}")
    grid = data.get("grid", {})
    if not isinstance(grid, dict):
        raise CampaignError(f"{path}: [grid] must be a table of \"controller.NAME\" = [values]")
    for key, values in grid.items():
        _param_key(key, f"{path}: [grid]")
        if key in camp.set:
            raise CampaignError(f"{path}: {key} is both in [set] and in [grid]")
        if not isinstance(values, list) or not values:
            raise CampaignError(f"{path}: [grid] {key} = {values!r}: must be a non-empty list")
        texts = [_set_value(v, f"{path}: [grid] {key}") for v in values]
        if len(set(texts)) != len(texts):
            raise CampaignError(f"{path}: [grid] {key}: {values!r} names one value twice")
        camp.grid[key] = texts
    return camp
