"""``rcci-cosim campaign``: seeds x scenarios x controllers x parameter grids, with statistics.

Campaign file (TOML)::

    name = "fig5-seeds"
    scenarios = ["fig5a", "fig5b"]        # names in models/scenarios/ or .toml paths
    controllers = ["PSSC", "DSMC"]        # ours (PSSC, DSMC, PSSC+; built if missing) or FMU paths
    plant = "models/fmu/RCCIEngine.fmu"   # optional, default ours
    seeds = { from = 1, count = 100 }     # or a list [1, 5, 9]; sets the plant's `seed`
    order = "gauss-seidel"                # optional, else each scenario's
    cycles = 100                          # optional, else each scenario's
    map = "map.toml"                      # optional connection map, as `run --map`
    [set]                                 # fixed overrides, as `run --set`
    "plant.cv_CA50" = 2.0
    [grid]                                # optional: every combination of these values
    "controller.N" = [3, 5, 10]

A relative path is taken from the working folder if it exists there, else
from the campaign file's folder. One job is one scenario x
controller x seed x grid point (:func:`expand`); it is exactly
``rcci-cosim run SCENARIO --plant P --controller C [--order O] [--cycles N]
[--map M] --set plant.seed=S --set ... --out DIR/runs/<job-id>``
(:meth:`Job.run_args`). The job id is a hash of the job's complete
specification: the scenario file's and the map's text, the SHA-256 of both
FMUs, order, cycles and every override (:func:`job_id`); any change gives a
new id, the same job the same id on every machine.

Results (``DIR``, default ``results/campaigns/<name>``)::

    DIR/runs/<job-id>/<controller>.csv, .json, _timing.csv   as `run` writes them
    DIR/runs/<job-id>/job.json        the job's keys and run arguments
    DIR/runs/<job-id>/result.json     status, exit code, error, cycles done, wall time
    DIR/campaign.csv                  one row per job: keys, every metric, status, error, wall time
    DIR/summary.md                    per scenario x controller (x grid point): mean, std, p5, p50,
                                      p95 of each metric; paired controller differences per seed
    DIR/boxplots.png                  box plots of the main metrics
    DIR/traces_<scenario>[_<point>].png   all seeds' CA50/IMEP traces, the per-cycle median bold

Resumable: a job whose ``result.json`` says ``completed`` is skipped; a job that
failed or never finished is run again. Ctrl-C stops the executor; every
finished job stays and the tables are written for what is there. A failed
job is recorded (status, error) and never stops the campaign. Exit status: 0
every job completed, 1 some job failed, 2 unusable input (one line), 130
interrupted (Ctrl-C), as every command.

Executors (:func:`run_campaign`): the job runner's local pool
(:func:`cosim.runtime.jobs.run_jobs`), or Dask (:func:`_run_dask`: one task per job;
the files travel as scattered bytes and are cached on each worker by SHA-256;
the task runs the job in the Dask worker's own isolated worker process,
:func:`_execute_here`). Either way no job runs in the CLI's process.
"""
from __future__ import annotations

import csv
import hashlib
import itertools
import json
import math
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, Iterable, List, Mapping, Optional, Sequence, Tuple

from cosim.tools.build import OUR_CONTROLLERS

FORMAT = "rcci-cosim-campaign/1"
ROLES = ("plant", "controller")
_KEYS = {"name", "scenarios", "controllers", "plant", "seeds", "order", "cycles", "map", "set", "grid"}
#: metrics of the box plots and the paired comparison (columns of campaign.csv)
MAIN_METRICS = ("CA50_rms", "IMEP_rms", "CA50_mae", "IMEP_mae", "CA50_max_overshoot_pct",
                "IMEP_max_overshoot_pct", "saturated_any", "misfires")
KEY_COLUMNS = ("job", "scenario", "controller", "seed", "point")
#: the job runner's status of a job that ran to its end (cosim.runtime.jobs.JobResult.status)
DONE = "completed"
STATUS_COLUMNS = ("status", "exit_code", "cycles_done", "wall_s", "error")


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


# -- jobs -------------------------------------------------------------------------------
@dataclass(frozen=True)
class Job:
    """One co-simulation of a campaign: ``rcci-cosim run`` with these arguments."""
    id: str
    scenario: str            # the scenario's name (its file's stem)
    controller: str          # label: PSSC, DSMC, or the FMU file's stem
    seed: int
    point: Tuple[Tuple[str, str], ...]   # grid point: (("controller.N", "5"), ...)
    scenario_path: Path
    plant_path: Path
    controller_path: Path
    sets: Tuple[str, ...]    # every --set item, seed first
    order: Optional[str] = None
    cycles: Optional[int] = None
    map_path: Optional[Path] = None

    @property
    def point_label(self) -> str:
        return ", ".join(f"{k}={v}" for k, v in self.point)

    def run_args(self, out_dir) -> List[str]:
        """The ``rcci-cosim`` arguments that run this job into ``out_dir``."""
        args = ["run", str(self.scenario_path), "--plant", str(self.plant_path),
                "--controller", str(self.controller_path)]
        if self.order:
            args += ["--order", self.order]
        if self.cycles is not None:
            args += ["--cycles", str(self.cycles)]
        if self.map_path is not None:
            args += ["--map", str(self.map_path)]
        for item in self.sets:
            args += ["--set", item]
        return args + ["--out", str(out_dir)]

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
    missing; CampaignError or ScenarioError (one line) for a missing file."""
    from cosim.tools import build as build_mod
    from cosim.fmi.fmu_io import sha256
    from cosim.loop.scenario import find_scenario, load_scenario

    base = camp.path.parent

    def existing(value: str, what: str) -> Path:
        p = _resolve(base, value)
        if not p.is_file():
            raise CampaignError(f"{camp.path}: {what} {value!r}: no such file")
        return p

    def ours(name: str) -> Path:  # built if missing; the message on stderr, with the progress
        return build_mod.ensure_fmus([name], Path(fmus_dir or build_mod.DEFAULT_OUT),
                                     echo=lambda text: print(text, file=sys.stderr))[0]

    plant = existing(camp.plant, "plant") if camp.plant else ours("RCCIEngine")
    controllers = {c: ours(c) if c in OUR_CONTROLLERS else existing(c, "controller") for c in camp.controllers}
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
    jobs = []
    for scen in scenarios:
        text = scen.read_text(encoding="utf-8")
        for label, (given, cpath) in zip(labels, controllers.items()):
            for seed in camp.seeds:
                for point in points:
                    sets = tuple([f"plant.seed={seed}"] + fixed + [f"{k}={v}" for k, v in point])
                    spec = {"format": FORMAT, "scenario": text, "plant": sha(plant), "controller": sha(cpath),
                            "map": cmap.read_text(encoding="utf-8") if cmap else None, "order": camp.order,
                            "cycles": camp.cycles, "set": list(sets)}
                    jobs.append(Job(id=job_id(spec), scenario=scen.stem, controller=label, seed=seed, point=point,
                                    scenario_path=scen.resolve(), plant_path=plant.resolve(),
                                    controller_path=cpath.resolve(), sets=sets, order=camp.order,
                                    cycles=camp.cycles, map_path=cmap.resolve() if cmap else None))
    return jobs


def check(jobs: Sequence[Job]) -> None:
    """Refuse unusable input before any job runs, as ``run`` does: each plant/controller pair
    against its interface contract, and the run plan (parameter names and values of
    ``[set]``, ``[grid]`` and the scenario, map, cycle clock) of every scenario x controller x
    grid point. Model descriptions only, no FMU is loaded here; FMUError/ValueError (exit 2)."""
    from cosim.loop import plan
    from cosim.loop.scenario import load_map, load_scenario, parse_overrides

    seen_pairs, seen_plans = set(), set()
    for j in jobs:
        key = (j.scenario_path, j.plant_path, j.controller_path, j.map_path, j.point)
        if key in seen_plans:
            continue
        seen_plans.add(key)
        scenario = load_scenario(j.scenario_path)
        cmap = load_map(j.map_path) if j.map_path else None
        overrides = parse_overrides(j.sets)
        if key[:4] not in seen_pairs:
            seen_pairs.add(key[:4])
            plan.require_interfaces(j.plant_path, [j.controller_path], scenario, cmap, overrides)
        plan.make_plan(j.plant_path, j.controller_path, scenario, order=j.order, cmap=cmap, overrides=overrides,
                       cycles=j.cycles)


# -- results of one job -------------------------------------------------------------------
RESULT = "result.json"
JOB = "job.json"


def job_dir(out: Path, job: Job) -> Path:
    return Path(out) / "runs" / job.id


def is_done(out: Path, job: Job) -> bool:
    """True if the job's result record says it completed."""
    try:
        return json.loads((job_dir(out, job) / RESULT).read_text())["status"] == DONE
    except (OSError, ValueError, KeyError, TypeError):
        return False


def write_job_file(out: Path, job: Job) -> None:
    d = job_dir(out, job)
    d.mkdir(parents=True, exist_ok=True)
    (d / JOB).write_text(json.dumps({**job.keys(), "grid": dict(job.point),
                                     "run_args": job.run_args(d)}, indent=2) + "\n", encoding="utf-8")


def write_result(out: Path, job: Job, record: Mapping[str, object]) -> None:
    """The job's result record (atomically: a half-written record never counts as done)."""
    d = job_dir(out, job)
    d.mkdir(parents=True, exist_ok=True)
    tmp = d / (RESULT + ".tmp")
    tmp.write_text(json.dumps(dict(record), indent=2) + "\n", encoding="utf-8")
    tmp.replace(d / RESULT)


def read_result(out: Path, job: Job) -> Optional[dict]:
    try:
        return json.loads((job_dir(out, job) / RESULT).read_text())
    except (OSError, ValueError):
        return None


def flat_metrics(m: Mapping[str, object]) -> Dict[str, float]:
    """Every number of :func:`cosim.loop.metrics.compute` as one flat column each
    (``CA50_rms``, ``CA50_step2_settling_cycles``, ``IMEP_seg3_ss_error``,
    ``saturated_SOI``, ``status_4``, ``solve_time_p95``, ...)."""
    row: Dict[str, float] = {"cycles": m["cycles"]}
    for name, o in m["outputs"].items():
        for k, v in o.items():
            if isinstance(v, (int, float)):
                row[f"{name}_{k}"] = v
        for i, st in enumerate(o["steps"], 1):
            row[f"{name}_step{i}_overshoot_pct"] = st["overshoot_pct"]
            row[f"{name}_step{i}_settling_cycles"] = st["settling_cycles"]
        for i, seg in enumerate(o["segments"], 1):
            for k in ("ss_error", "mae", "ss_error_adm"):
                if k in seg:
                    row[f"{name}_seg{i}_{k}"] = seg[k]
    for k, v in m["saturated_cycles"].items():
        row[f"saturated_{k}"] = v
    if "misfires" in m:
        row["misfires"] = m["misfires"]
    for code, n in sorted(m.get("status_counts", {}).items(), key=lambda kv: int(kv[0])):
        row[f"status_{code}"] = n
    for k, v in m.get("solve_time", {}).items():
        row[f"solve_time_{k}"] = v
    return row


def job_csv(out: Path, job: Job) -> Optional[Path]:
    """The job's result CSV (as `run` names it), if it was written."""
    rec = read_result(out, job) or {}
    if rec.get("csv"):
        p = job_dir(out, job) / rec["csv"]
        if p.is_file():
            return p
    found = [p for p in job_dir(out, job).glob("*.csv") if not p.stem.endswith("_timing")]
    return found[0] if len(found) == 1 else None


def job_row(out: Path, job: Job) -> Dict[str, object]:
    """The campaign.csv row of one job (keys, metrics of what it computed, status)."""
    rec = read_result(out, job)
    row: Dict[str, object] = dict(job.keys())
    if rec is None:
        row.update(status="missing", exit_code="", cycles_done="", wall_s="", error="")
        return row
    row.update(status=rec.get("status"), exit_code=rec.get("exit_code"), cycles_done=rec.get("cycles_done"),
               wall_s=rec.get("wall_s"), error=rec.get("error") or "")
    if rec.get("status") == DONE:
        found = rec.get("metrics")
        if found is None:
            found = job_metrics(out, job)
        if isinstance(found, str):
            row["error"] = found
        else:
            row.update(found)
    return row


def job_metrics(out: Path, job: Job):
    """:func:`flat_metrics` of the job's CSV, or the one-line reason it has none."""
    from cosim.loop import metrics

    path = job_csv(out, job)
    if path is None:
        return "metrics: no result CSV"
    try:
        return flat_metrics(metrics.compute(path))
    except (OSError, ValueError, KeyError) as exc:  # an unreadable CSV: recorded, never fatal
        return f"metrics: {exc}"


def write_table(out: Path, jobs: Sequence[Job]) -> Tuple[Path, List[Dict[str, object]]]:
    """DIR/campaign.csv: one row per job; metric columns are the union over all jobs."""
    rows = [job_row(out, j) for j in jobs]
    keys = list(KEY_COLUMNS) + list(dict.fromkeys(k for j in jobs for k, _ in j.point))
    metric_cols: List[str] = []
    seen = set(keys) | set(STATUS_COLUMNS)
    for r in rows:
        for k in r:
            if k not in seen:
                seen.add(k)
                metric_cols.append(k)
    cols = keys + metric_cols + list(STATUS_COLUMNS)
    path = Path(out) / "campaign.csv"
    tmp = path.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=cols, restval="", lineterminator="\n")
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if v is None else v) for k, v in r.items()})
    tmp.replace(path)
    return path, rows


# -- statistics -----------------------------------------------------------------------------
STATS = ("n", "mean", "std", "p5", "p50", "p95")


def stats(values: Iterable[float]) -> Dict[str, float]:
    """n, mean, std (ddof 1; 0 for one value), p5, p50, p95 of the finite values."""
    import numpy as np

    v = np.asarray([x for x in values if isinstance(x, (int, float)) and math.isfinite(x)], float)
    if v.size == 0:
        return {"n": 0}
    p5, p50, p95 = np.percentile(v, [5, 50, 95])
    return {"n": int(v.size), "mean": float(v.mean()), "std": float(v.std(ddof=1)) if v.size > 1 else 0.0,
            "p5": float(p5), "p50": float(p50), "p95": float(p95)}


def _numeric_columns(rows: Sequence[Mapping[str, object]]) -> List[str]:
    cols: List[str] = []
    for r in rows:
        for k, v in r.items():
            if k in KEY_COLUMNS or k in STATUS_COLUMNS or k in cols:
                continue
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                cols.append(k)
    return cols


def _fmt(x) -> str:
    if isinstance(x, int):
        return str(x)
    return f"{x:.4g}" if isinstance(x, float) else str(x)


def groups(rows: Sequence[Mapping[str, object]]) -> Dict[Tuple[str, str, str], List[Mapping[str, object]]]:
    """(scenario, point, controller) -> the rows of completed jobs, in campaign order."""
    out: Dict[Tuple[str, str, str], List[Mapping[str, object]]] = {}
    for r in rows:
        out.setdefault((r["scenario"], r["point"], r["controller"]), [])
        if r["status"] == DONE:
            out[(r["scenario"], r["point"], r["controller"])].append(r)
    return out


def paired(rows: Sequence[Mapping[str, object]], a: str, b: str, scenario: str, point: str,
           metric: str) -> List[float]:
    """metric(a) - metric(b) for every seed where both completed."""
    by = {}
    for r in rows:
        if r["status"] == DONE and r["scenario"] == scenario and r["point"] == point and metric in r:
            by[(r["controller"], r["seed"])] = r[metric]
    return [by[(a, s)] - by[(b, s)] for (c, s) in list(by) if c == a and (b, s) in by
            and isinstance(by[(a, s)], (int, float)) and isinstance(by[(b, s)], (int, float))]


#: |difference| up to this is rounding (fig5a: PSSC and DSMC agree to 1e-14 where no constraint binds)
TIE = 1e-9


def tally(diffs: Sequence[float]) -> str:
    """``smaller/equal/larger``: seeds where the first controller's metric is below, within TIE of,
    or above the second's."""
    smaller, larger = sum(d < -TIE for d in diffs), sum(d > TIE for d in diffs)
    return f"{smaller}/{len(diffs) - smaller - larger}/{larger}"


def write_summary(out: Path, camp: Campaign, rows: Sequence[Mapping[str, object]],
                  pngs: Sequence[Path] = ()) -> Path:
    """DIR/summary.md: per group the statistics of every metric; paired differences per seed."""
    g = groups(rows)
    n_ok = sum(r["status"] == DONE for r in rows)
    failed = [r for r in rows if r["status"] != DONE]
    lines = [f"# Campaign `{camp.name}`", "",
             f"{len(rows)} jobs ({len(camp.scenarios)} scenario(s) x {len(camp.controllers)} controller(s) x "
             f"{len(camp.seeds)} seed(s) x {max(1, math.prod(len(v) for v in camp.grid.values()))} grid point(s)): "
             f"{n_ok} completed, {len(failed)} not. Statistics over the seeds of the completed jobs; "
             "p5/p50/p95 are percentiles (linear interpolation), std has ddof 1. Metrics: `cosim/loop/metrics.py`; "
             "every job's values are in `campaign.csv`.", ""]
    if camp.set:
        lines += ["Fixed overrides: " + ", ".join(f"`{k}={v}`" for k, v in camp.set.items()) + ".", ""]
    ctrls = _labels(camp)
    scen_points = list(dict.fromkeys((s, p) for s, p, _ in g))
    if len(ctrls) >= 2:
        lines += ["## Paired differences per seed", "",
                  "For each seed, metric(first) - metric(second) on the same noise realisation; negative means "
                  "the first controller has the smaller error. `smaller/equal/larger`: seeds where the first "
                  f"controller's value is below, within {TIE:g} of (rounding), or above the second's.", "",
                  "| scenario | grid point | difference | metric | n | mean | std | p5 | p50 | p95 | smaller/equal/larger |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
        for s, p in scen_points:
            for a, b in itertools.combinations(ctrls, 2):
                for m in MAIN_METRICS:
                    d = paired(rows, a, b, s, p, m)
                    st = stats(d)
                    if st["n"]:
                        lines.append(f"| {s} | {p or '-'} | {a} - {b} | {m} | {st['n']} | "
                                     + " | ".join(_fmt(st[k]) for k in STATS[1:])
                                     + f" | {tally(d)} |")
        lines.append("")
    lines += ["## Main metrics", "",
              "| scenario | grid point | controller | metric | " + " | ".join(STATS) + " |",
              "|---|---|---|---|" + "---|" * len(STATS)]
    for (s, p, c), rs in g.items():
        for m in MAIN_METRICS:
            st = stats(r.get(m) for r in rs)
            lines.append(f"| {s} | {p or '-'} | {c} | {m} | " + " | ".join(_fmt(st.get(k, "")) for k in STATS) + " |")
    lines += ["", "## Every metric", ""]
    for (s, p, c), rs in g.items():
        lines += [f"### {s} / {c}" + (f" / {p}" if p else ""), "",
                  "| metric | " + " | ".join(STATS) + " |", "|---|" + "---|" * len(STATS)]
        for m in _numeric_columns(rs):
            st = stats(r.get(m) for r in rs)
            lines.append(f"| {m} | " + " | ".join(_fmt(st.get(k, "")) for k in STATS) + " |")
        lines.append("")
    if failed:
        lines += ["## Jobs that did not complete", "", "| job | scenario | controller | seed | grid point | status | "
                  "error |", "|---|---|---|---|---|---|---|"]
        for r in failed:
            err = str(r.get("error", "")).replace("|", "\\|").replace("\n", " ")[:300]
            lines.append(f"| {r['job']} | {r['scenario']} | {r['controller']} | {r['seed']} | {r['point'] or '-'} "
                         f"| {r['status']} | {err} |")
        lines.append("")
    if pngs:
        lines += ["## Figures", ""] + [f"![{p.stem}]({p.name})" for p in pngs] + [""]
    path = Path(out) / "summary.md"
    path.write_text("\n".join(lines), encoding="utf-8")
    return path


# -- figures ------------------------------------------------------------------------------------
def _safe(text: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in text).strip("_")


def plot_boxes(out: Path, rows: Sequence[Mapping[str, object]]) -> Optional[Path]:
    """DIR/boxplots.png: one panel per main metric, one box per scenario/point/controller."""
    from cosim.tools.plotting import plt, save_figure

    g = {k: v for k, v in groups(rows).items() if v}
    if not g:
        return None
    metrics_ = [m for m in MAIN_METRICS if any(m in r for rs in g.values() for r in rs)]
    fig, axes = plt.subplots(len(metrics_), 1, figsize=(max(6.0, 0.9 * len(g) + 2), 2.6 * len(metrics_)),
                             squeeze=False)
    labels = [f"{s}\n{p}\n{c}" if p else f"{s}\n{c}" for s, p, c in g]
    for ax, m in zip(axes[:, 0], metrics_):
        data = [[r[m] for r in rs if isinstance(r.get(m), (int, float))] for rs in g.values()]
        ax.boxplot(data, whis=(5, 95), showfliers=True)
        ax.set_xticks(range(1, len(labels) + 1))
        ax.set_xticklabels(labels, fontsize=7)
        ax.set_ylabel(m, fontsize=8)
        ax.grid(alpha=0.3)
    return save_figure(fig, "Per-seed metrics (box: p25-p75, line: median, whiskers: p5-p95)",
                       Path(out) / "boxplots.png")


def plot_traces(out: Path, jobs: Sequence[Job]) -> List[Path]:
    """One PNG per scenario (x grid point): CA50 and IMEP of every seed, thin; the per-cycle
    median over the seeds bold; the target dashed; one column per controller."""
    import numpy as np
    from cosim.loop.results import read_results

    from cosim.tools.plotting import LABELS, _finish, plt

    by: Dict[Tuple[str, str], Dict[str, List[Path]]] = {}
    for j in jobs:
        if is_done(out, j):
            p = job_csv(out, j)
            if p is not None:
                by.setdefault((j.scenario, j.point_label), {}).setdefault(j.controller, []).append(p)
    pngs = []
    for (scen, point), ctrls in by.items():
        fig, axes = plt.subplots(2, len(ctrls), figsize=(5.0 * len(ctrls), 6.0), squeeze=False, sharey="row")
        for col, (ctrl, paths) in enumerate(ctrls.items()):
            data = [read_results(p) for p in paths]
            n = min(len(d) for d in data)
            for row, y in enumerate(("CA50", "IMEP")):
                ax = axes[row, col]
                k = data[0]["cycle"][:n]
                stack = np.vstack([d[y][:n] for d in data])
                for trace in stack:
                    ax.plot(k, trace, color="0.6", lw=0.5, alpha=0.5)
                ax.plot(k, np.median(stack, axis=0), color="C0", lw=2.0, label=f"median of {len(data)} seeds")
                ax.plot(k, data[0][f"{y}_ref"][:n], "k--", lw=1.0, label="target")
                ax.set_ylabel(LABELS[y])
                ax.grid(alpha=0.3)
                if row == 0:
                    ax.set_title(ctrl)
                    ax.legend(fontsize=7, loc="best")
            axes[1, col].set_xlabel("engine cycle")
        title = f"{scen}" + (f" ({point})" if point else "") + ": every seed (grey), median (blue)"
        pngs.append(_finish(fig, axes[-1, 0], title,
                            Path(out) / f"traces_{_safe(scen + ('_' + point if point else ''))}.png"))
    return pngs


def write_reports(out: Path, camp: Campaign, jobs: Sequence[Job], figures: bool = True) -> Tuple[Path, Path, int]:
    """campaign.csv, the figures and summary.md for what is in DIR; returns (csv, md, failed count)."""
    table, rows = write_table(out, jobs)
    pngs: List[Path] = []
    if figures:
        box = plot_boxes(out, rows)
        pngs = ([box] if box else []) + plot_traces(out, jobs)
    md = write_summary(out, camp, rows, pngs)
    return table, md, sum(r["status"] != DONE for r in rows)


# -- progress -------------------------------------------------------------------------------------
class Bar:
    """done/failed/remaining and an ETA on one line (a terminal) or one line per 10 % (a file)."""

    def __init__(self, total: int, skipped: int, stream=None):
        self.total, self.skipped = total, skipped
        self.done = self.failed = 0
        self.stream = stream if stream is not None else sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.start = time.perf_counter()
        self._last_decile = -1

    @property
    def remaining(self) -> int:
        return self.total - self.skipped - self.done - self.failed

    def line(self) -> str:
        ran = self.done + self.failed
        elapsed = time.perf_counter() - self.start
        eta = elapsed / ran * self.remaining if ran else float("nan")
        frac = (self.total - self.remaining) / max(1, self.total)
        bar = "#" * int(30 * frac)
        eta_s = f"{eta:.0f} s" if math.isfinite(eta) else "-"
        skipped = f" ({self.skipped} already done)" if self.skipped else ""
        return (f"[{bar:<30}] done {self.done + self.skipped}{skipped}, failed {self.failed}, "
                f"remaining {self.remaining}, {elapsed:.0f} s, ETA {eta_s}")

    def update(self, ok: bool) -> None:
        if ok:
            self.done += 1
        else:
            self.failed += 1
        decile = int(10 * (self.total - self.remaining) / max(1, self.total))
        if self.tty:
            self.stream.write("\r" + self.line())
        elif decile != self._last_decile or self.remaining == 0:
            self._last_decile = decile
            self.stream.write(self.line() + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


# -- executors ----------------------------------------------------------------------------------
#: on_result(job, record): the job's result record (:func:`record_of`)
OnResult = Callable[[Job, Dict[str, object]], None]


def _worker_cache() -> Path:
    """The folder where a Dask worker keeps the FMUs and files it was sent, by SHA-256."""
    import os
    import tempfile

    return Path(os.environ.get("RCCI_COSIM_CACHE") or Path(tempfile.gettempdir()) / f"rcci-cosim-cache-{os.getuid()}")


def _materialize(sha: str, name: str, data: bytes) -> Path:
    """``data`` as ``<cache>/<sha>/<name>`` (written once per worker machine; checked against ``sha``)."""
    import os

    path = _worker_cache() / sha / name
    if not path.is_file():
        if hashlib.sha256(data).hexdigest() != sha:
            raise ValueError(f"{name}: the bytes received do not have SHA-256 {sha}")
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{name}.{os.getpid()}.tmp")
        tmp.write_bytes(data)
        tmp.replace(path)
    return path


def _dask_files(jobs: Sequence[Job]) -> Dict[Path, Tuple[str, str]]:
    """Every file the jobs need on a worker: local path -> (SHA-256, file name)."""
    from cosim.fmi.fmu_io import sha256

    files: Dict[Path, Tuple[str, str]] = {}
    for j in jobs:
        for p in (j.scenario_path, j.plant_path, j.controller_path, j.map_path):
            if p is not None and p not in files:
                files[p] = (sha256(p), p.name)
    return files


def _dask_task(job: Job, files: Mapping[str, Tuple[str, str, bytes]],
               step_timeout: Optional[float] = None) -> Tuple[Dict[str, object], Dict[str, bytes]]:
    """Run one job on a Dask worker: the files it was sent are cached there by SHA-256, the job
    runs in the worker's isolated child process (:mod:`cosim.runtime.jobs`) into a scratch folder, and
    the record and every file the run wrote come back to the client."""
    import dataclasses
    import tempfile

    local = {role: _materialize(*spec) for role, spec in files.items()}
    job = dataclasses.replace(job, scenario_path=local["scenario"], plant_path=local["plant"],
                              controller_path=local["controller"], map_path=local.get("map"))
    with tempfile.TemporaryDirectory(prefix=f"rcci-{job.id}-") as tmp:
        record = _execute_here(job, Path(tmp), step_timeout)
        written = {p.name: p.read_bytes() for p in Path(tmp).iterdir() if p.is_file()}
    return record, written


def _run_dask(todo: Sequence[Job], out: Path, address: str, workers: Optional[int], on_result: OnResult,
              step_timeout: Optional[float] = None) -> None:
    """Every job as one Dask task (``address``: a scheduler, or ``local`` for a LocalCluster of
    ``workers`` processes with one thread each). The FMUs, scenario and map files are
    scattered once and reach the workers through Dask, never through a shared path."""
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise RuntimeError("--dask needs the distributed package: pip install 'rcci-cosim[dask]'") from None
    from cosim.runtime.jobs import default_workers

    cluster = None
    if address == "local":
        import logging

        cluster = LocalCluster(n_workers=workers or default_workers(), threads_per_worker=1, processes=True,
                               dashboard_address=None, silence_logs=logging.ERROR)
    client = Client(cluster or address)
    try:
        blobs = {p: (sha, name, client.scatter(p.read_bytes(), hash=False))
                 for p, (sha, name) in _dask_files(todo).items()}
        futures = {}
        for j in todo:
            roles = {"scenario": j.scenario_path, "plant": j.plant_path, "controller": j.controller_path,
                     "map": j.map_path}
            futures[client.submit(_dask_task, j, {r: blobs[p] for r, p in roles.items() if p is not None},
                                  step_timeout, key=f"rcci-cosim-job-{j.id}", pure=False, retries=0)] = j
        for fut in as_completed(futures):
            job = futures[fut]
            try:
                record, written = fut.result()
            except Exception as exc:  # the worker died or the task raised: recorded, never fatal
                record, written = {"status": "failed", "exit_code": 1, "error": f"Dask task: {exc!r}",
                                   "cycles_done": 0, "wall_s": None, "csv": None}, {}
            d = job_dir(out, job)
            d.mkdir(parents=True, exist_ok=True)
            for name, data in written.items():
                (d / name).write_bytes(data)
            on_result(job, record)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def job_spec(job: Job, out_dir: Path, step_timeout: Optional[float] = None):
    """The job as the job runner's :class:`cosim.runtime.jobs.JobSpec` (the same run as :meth:`Job.run_args`)."""
    from cosim.runtime.jobs import JobSpec

    spec = JobSpec(scenario=str(job.scenario_path), plant=str(job.plant_path), controller=str(job.controller_path),
                   out=str(out_dir), order=job.order, cycles=job.cycles,
                   map=str(job.map_path) if job.map_path else None, set=list(job.sets), progress=False)
    if step_timeout is not None:
        spec.step_timeout = float(step_timeout)
    return spec


def record_of(result) -> Dict[str, object]:
    """A job's ``result.json`` from the runner's :class:`cosim.runtime.jobs.JobResult`: status, exit code,
    error, signal, result CSV (file name), cycles done, wall time of the job in its worker
    [s], of the co-simulation itself (``cosim_s``: instantiation, initialization, cycles) and
    of its cycle loop alone (``loop_s``)."""
    return {"status": result.status, "exit_code": result.exit_code, "error": result.error, "signal": result.signal,
            "csv": Path(result.csv).name if result.csv else None, "cycles_done": result.cycles_done,
            "wall_s": round(result.wall_seconds, 4), "cosim_s": result.run.get("seconds"),
            "loop_s": result.run.get("loop_seconds")}


def _run_local(todo: Sequence[Job], out: Path, workers: Optional[int], on_result: OnResult,
               step_timeout: Optional[float] = None) -> None:
    """The local pool of the job runner (:func:`cosim.runtime.jobs.run_jobs`), ``workers`` isolated processes."""
    from cosim.runtime.jobs import default_workers, run_jobs

    specs = [job_spec(j, job_dir(out, j), step_timeout) for j in todo]
    by_out = {s.out: j for s, j in zip(specs, todo)}
    run_jobs(specs, workers=workers or default_workers(),
             on_result=lambda r: on_result(by_out[r.spec.out], record_of(r)))


#: per thread of a Dask worker, the isolated worker process it keeps for its jobs (``.worker``)
_ISOLATED = threading.local()


def _execute_here(job: Job, out_dir: Path, step_timeout: Optional[float] = None) -> Dict[str, object]:
    """Run one job in this process's isolated worker (:class:`cosim.runtime.isolation.Worker`), reused for
    the next job while it is alive and holds no other version of the job's FMUs (the runner's
    rule, :meth:`~cosim.runtime.isolation.Worker.can_run`); a fresh one otherwise. One per thread, so a
    Dask worker with several threads runs one job per thread. A crashing or hanging
    FMU ends only that worker and comes back as the job's record."""
    from cosim.runtime.isolation import Worker
    from cosim.runtime.jobs import result_of, task_for

    spec = job_spec(job, out_dir, step_timeout)
    task = task_for(spec)
    worker = getattr(_ISOLATED, "worker", None)
    if worker is None or not worker.can_run(task):
        if worker is not None:
            worker.close()
        worker = _ISOLATED.worker = Worker(capture=True)
    worker.submit(task)
    return record_of(result_of(spec, worker.wait(), task))


def _reports_current(out: Path, jobs: Sequence[Job]) -> bool:
    """campaign.csv and summary.md exist and are newer than every job's result record."""
    try:
        written = min((out / "campaign.csv").stat().st_mtime, (out / "summary.md").stat().st_mtime)
        return all((job_dir(out, j) / RESULT).stat().st_mtime <= written for j in jobs)
    except OSError:
        return False


def run_campaign(path, out: Optional[Path] = None, *, workers: Optional[int] = None, dask: Optional[str] = None,
                 map_path=None, fmus_dir: Optional[Path] = None, figures: bool = True,
                 step_timeout: Optional[float] = None, stream=None) -> int:
    """Load, expand, run what is not done, write the tables; the exit status (0 all completed, 1 not,
    130 interrupted).
    ``map_path`` replaces the campaign file's ``map``."""
    camp = load_campaign(path)
    if map_path is not None:
        camp.map = str(Path(map_path).resolve())
    jobs = expand(camp, fmus_dir)
    check(jobs)
    out = Path(out) if out else Path("results") / "campaigns" / camp.name
    out.mkdir(parents=True, exist_ok=True)
    stream = stream if stream is not None else sys.stderr
    todo = [j for j in jobs if not is_done(out, j)]
    for j in todo:
        write_job_file(out, j)
    from cosim.runtime.jobs import default_workers

    n = workers or default_workers()
    where = f"Dask {dask}" + (f" ({n} worker processes)" if dask == "local" else "") if dask else \
        f"{n} local worker(s)"
    print(f"campaign {camp.name}: {len(jobs)} jobs, {len(jobs) - len(todo)} already done, "
          f"{len(todo)} to run on {where}; results in {out}", file=stream)
    bar = Bar(len(jobs), len(jobs) - len(todo), stream)

    def on_result(job: Job, record: Dict[str, object]) -> None:
        if record.get("status") == DONE:  # kept in the record: a rerun's tables need not read the CSVs again
            record = {**record, "metrics": job_metrics(out, job)}
        write_result(out, job, record)
        if record.get("status") != "interrupted":  # a job stopped by Ctrl-C did not fail: it runs again
            bar.update(record.get("status") == DONE)

    interrupted = False
    started = time.perf_counter()
    try:
        if todo:
            if dask:
                _run_dask(todo, out, dask, workers, on_result, step_timeout)
            else:
                _run_local(todo, out, workers, on_result, step_timeout)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        bar.close()
    ran = bar.done + bar.failed
    if ran or not _reports_current(out, jobs):
        table, md, failed = write_reports(out, camp, jobs, figures)
    else:  # nothing ran and the reports are newer than every result: they stand
        table, md = out / "campaign.csv", out / "summary.md"
        failed = sum(not is_done(out, j) for j in jobs)
    print(f"{ran} job(s) run in {time.perf_counter() - started:.1f} s: {bar.done} completed, {bar.failed} failed; "
          f"{len(jobs) - failed} of {len(jobs)} complete", file=stream)
    if interrupted:
        print(f"interrupted: the {ran} finished job(s) are kept; rerun the same command to run the rest",
              file=stream)
    print(f"table:   {table}\nsummary: {md}", file=stream)
    from cosim.runtime.isolation import EXIT_CODES

    return EXIT_CODES["interrupted"] if interrupted else 0 if failed == 0 else 1
