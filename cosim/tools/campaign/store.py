"""A campaign's results folder: per job ``job.json`` and ``result.json``, its CSV and metrics; ``campaign.csv``."""
from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

from cosim.tools.campaign.expand import Job

KEY_COLUMNS = ("job", "scenario", "controller", "seed", "point")
#: the job runner's status of a job that ran to its end (cosim.runtime.jobs.JobResult.status)
DONE = "completed"
STATUS_COLUMNS = ("status", "exit_code", "cycles_done", "wall_s", "error")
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
