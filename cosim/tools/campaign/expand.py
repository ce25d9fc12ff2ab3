"""A campaign's jobs: :class:`Job`, its id (a hash of its complete specification), :func:`expand`, :func:`check`."""
from __future__ import annotations

import hashlib
import itertools
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

from cosim.runtime.jobs import JobSpec
from cosim.tools.build import OUR_CONTROLLERS
from cosim.tools.campaign.file import Campaign, CampaignError

FORMAT = "rcci-cosim-campaign/1"


@dataclass(frozen=True)
class Job:
    """One co-simulation of a campaign: its keys and its run (``rcci-cosim run`` with :meth:`run_args`)."""
    id: str
    scenario: str            # the scenario's name (its file's stem)
    controller: str          # label: PSSC, DSMC, or the FMU file's stem
    seed: int
    point: Tuple[Tuple[str, str], ...]   # grid point: (("controller.N", "5"), ...)
    run: JobSpec             # the run without its output folder; every --set item, seed first

    @property
    def point_label(self) -> str:
        return ", ".join(f"{k}={v}" for k, v in self.point)

    def run_args(self, out_dir) -> List[str]:
        """The ``rcci-cosim`` arguments that run this job into ``out_dir``."""
        return self.run.run_args(out_dir)

    def keys(self) -> Dict[str, object]:
        """job, scenario, controller, seed, point (label) and one column per grid key."""
        return {"job": self.id, "scenario": self.scenario, "controller": self.controller, "seed": self.seed,
                "point": self.point_label, **dict(self.point)}


def job_id(spec: Mapping[str, object]) -> str:
    """16 hex digits of the SHA-256 of the job's canonical specification."""
    text = json.dumps(spec, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


def _labels(camp: Campaign) -> List[str]:
    """The controllers' labels: our name (PSSC, DSMC, PSSC+), else the FMU file's stem."""
    return [c if c in OUR_CONTROLLERS else Path(c).stem for c in camp.controllers]


def _resolve(base: Path, value: str) -> Path:
    p = Path(value).expanduser()
    return p if p.is_absolute() or p.exists() else (base / p)


def expand(camp: Campaign, fmus_dir: Optional[Path] = None) -> List[Job]:
    """Every job of the campaign (scenario, controller, seed, grid point in that nesting),
    our FMUs (PSSC, DSMC, PSSC+, RCCIEngine) built into ``fmus_dir`` (default models/fmu/) if
    missing, our controllers for each scenario and grid point (:func:`cosim.tools.build.controller_for`:
    a native controller's variant); CampaignError or ScenarioError (one line) for a missing file."""
    from cosim.tools import build as build_mod
    from cosim.fmi.fmu_io import sha256
    from cosim.loop.scenario import find_scenario, load_scenario, parse_overrides

    base = camp.path.parent

    def existing(value: str, what: str) -> Path:
        p = _resolve(base, value)
        if not p.is_file():
            raise CampaignError(f"{camp.path}: {what} {value!r}: no such file")
        return p

    def to_stderr(text: str) -> None:  # build messages go to stderr, with the progress
        print(text, file=sys.stderr)

    plant = existing(camp.plant, "plant") if camp.plant else build_mod.plant_fmu(
        None, fmus_dir, echo=to_stderr)  # native or pythonfmu: fmu_kind()
    controllers = {c: c if c in OUR_CONTROLLERS else existing(c, "controller") for c in camp.controllers}
    labels = _labels(camp)
    if len(set(labels)) != len(labels):
        raise CampaignError(f"{camp.path}: controllers {camp.controllers!r}: two share the label (file stem)")
    cmap = existing(camp.map, "map") if camp.map else None
    scenarios = []
    for s in camp.scenarios:
        p = find_scenario(_resolve(base, s) if s.endswith(".toml") else s)
        load_scenario(p)  # unusable: ScenarioError now, not in every job
        scenarios.append(p)
    if len({p.stem for p in scenarios}) != len(scenarios):
        raise CampaignError(f"{camp.path}: scenarios {camp.scenarios!r}: two share a name")

    digest: Dict[Path, str] = {}

    def sha(p: Path) -> str:
        if p not in digest:
            digest[p] = sha256(p)
        return digest[p]

    fixed = [f"{k}={v}" for k, v in camp.set.items()]
    grid_keys = list(camp.grid)
    points = [tuple(zip(grid_keys, values)) for values in itertools.product(*(camp.grid[k] for k in grid_keys))]
    chosen = {(scen, given, point): build_mod.controller_for(
        given, load_scenario(scen), parse_overrides(fixed + [f"{k}={v}" for k, v in point]), fmus_dir, to_stderr)
        for scen in scenarios for given in controllers.values() for point in points}
    jobs = []
    for scen in scenarios:
        text = scen.read_text(encoding="utf-8")
        for label, given in zip(labels, controllers.values()):
            for seed in camp.seeds:
                for point in points:
                    sets = tuple([f"plant.seed={seed}"] + fixed + [f"{k}={v}" for k, v in point])
                    ctrl = chosen[(scen, given, point)]
                    spec = {"format": FORMAT, "scenario": text, "plant": sha(plant), "controller": sha(ctrl.path),
                            "map": cmap.read_text(encoding="utf-8") if cmap else None, "order": camp.order,
                            "cycles": camp.cycles, "set": list(sets)}
                    run = JobSpec(scen.resolve(), plant.resolve(), ctrl.path.resolve(), order=camp.order,
                                  cycles=camp.cycles, map=cmap.resolve() if cmap else None, set=list(sets),
                                  progress=False, controller_variant=ctrl.variant)
                    jobs.append(Job(id=job_id(spec), scenario=scen.stem, controller=label, seed=seed, point=point,
                                    run=run))
    return jobs


def check(jobs: Sequence[Job], where="campaign") -> None:
    """Refuse unusable input before any job runs, as ``run`` does: each plant/controller pair
    against its interface contract, and the run plan (parameter names and values of
    ``[set]``, ``[grid]`` and the scenario, map, cycle clock) of every scenario x controller x
    grid point. Model descriptions only, no FMU is loaded here; CampaignError (exit 2) naming
    ``where`` (the campaign file), the scenario, controller and grid point, then the reason."""
    from cosim.fmi.fmu_io import FMUError
    from cosim.loop import plan
    from cosim.loop.scenario import load_map, load_scenario, parse_overrides

    seen_pairs, seen_plans = set(), set()
    for j in jobs:
        r = j.run
        key = (r.scenario, r.plant, r.controller, r.map, j.point)
        if key in seen_plans:
            continue
        seen_plans.add(key)
        try:
            scenario = load_scenario(Path(r.scenario))
            cmap = load_map(r.map) if r.map else None
            overrides = parse_overrides(r.set)
            if key[:4] not in seen_pairs:
                seen_pairs.add(key[:4])
                plan.require_interfaces(Path(r.plant), [Path(r.controller)], scenario, cmap, overrides)
            plan.make_plan(Path(r.plant), Path(r.controller), scenario, order=r.order, cmap=cmap,
                           overrides=overrides, cycles=r.cycles)
        except (FMUError, ValueError) as exc:
            point = f", grid point {j.point_label}" if j.point else ""
            raise CampaignError(f"{where}: scenario {j.scenario} x controller {j.controller}{point} ([set], "
                                f"[grid], map): {exc}") from None
