"""Tracking metrics of one co-simulation run (from its CSV and metadata JSON).

Per output (CA50 [CAD], IMEP [kPa]), against the target ``<y>_ref`` (and,
where the controller reports it, against the admissible reference ``<y>_adm``):

* ``mae``, ``rms``: mean absolute and root-mean-square error over all cycles;
* ``steps``: every change of the output's own target (and the first segment,
  as a step from the first measured value, if that differs from the first
  target by more than the settling band). For each: ``overshoot_pct``, the
  largest excursion beyond the new target in the step's direction, in % of
  the step size, within the segment; ``settling_cycles``, cycles from the
  step until the output stays inside the band around the new target for the
  rest of the segment (None if it never does). Band = max(5 % of the step,
  SETTLE_ABS of the output);
* ``segments``: per constant-target segment, ``ss_error`` = mean(y - target)
  over the segment's last third (at most 10 cycles).

Per run: ``saturated_cycles`` (cycles whose applied SOI or FQ lies at a bound
of the controller within 1e-6), ``status_counts`` (controller status codes),
``solve_time`` statistics [s] (from the timing CSV), ``misfires``.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Dict, List, Optional

import numpy as np
from cosim.loop.results import read_results

OUTPUTS = ("CA50", "IMEP")
SETTLE_ABS = {"CA50": 0.25, "IMEP": 5.0}  # CAD, kPa
SAT_TOL = 1e-6


def segments(target: np.ndarray) -> List[tuple]:
    """(start, end) index ranges (end exclusive) of constant target."""
    change = np.flatnonzero(np.diff(target) != 0) + 1
    starts = np.r_[0, change]
    ends = np.r_[change, len(target)]
    return list(zip(starts.tolist(), ends.tolist()))


def _step_metrics(y, r, start, end, before, band_abs):
    after = float(r[start])
    delta = after - before
    band = max(0.05 * abs(delta), band_abs)
    seg_y = y[start:end]
    excursion = (seg_y - after) * np.sign(delta)
    overshoot = max(0.0, float(np.max(excursion))) / abs(delta) * 100.0 if delta != 0 else 0.0
    inside = np.abs(seg_y - after) <= band
    settling = None
    if inside[-1]:
        outside = np.flatnonzero(~inside)
        settling = int(outside[-1] + 1) if outside.size else 0
    return {"cycle": start + 1, "from": before, "to": after, "overshoot_pct": overshoot,
            "settling_cycles": settling, "band": band}


def output_metrics(data, name: str) -> dict:
    y = np.asarray(data[name], float)
    r = np.asarray(data[f"{name}_ref"], float)
    e = y - r
    out = {"mae": float(np.mean(np.abs(e))), "rms": float(np.sqrt(np.mean(e ** 2))),
           "max_abs": float(np.max(np.abs(e)))}
    adm = f"{name}_adm"
    if adm in data.dtype.names:
        ea = y - np.asarray(data[adm], float)
        out["mae_adm"] = float(np.mean(np.abs(ea)))
        out["rms_adm"] = float(np.sqrt(np.mean(ea ** 2)))
    steps, segs = [], []
    for i, (s, t) in enumerate(segments(r)):
        n_tail = max(1, min(10, (t - s) // 3))
        seg = {"cycle": s + 1, "end_cycle": t, "target": float(r[s]),
               "ss_error": float(np.mean(e[t - n_tail:t])), "mae": float(np.mean(np.abs(e[s:t])))}
        if adm in data.dtype.names:
            seg["adm_end"] = float(data[adm][t - 1])
            seg["ss_error_adm"] = float(np.mean(y[t - n_tail:t] - np.asarray(data[adm][t - n_tail:t], float)))
        segs.append(seg)
        before = float(r[s - 1]) if i > 0 else float(y[0])
        if i > 0 or abs(r[s] - before) > SETTLE_ABS[name]:
            steps.append(_step_metrics(y, r, s, t, before, SETTLE_ABS[name]))
    out["steps"] = steps
    out["segments"] = segs
    out["max_overshoot_pct"] = max((st["overshoot_pct"] for st in steps), default=0.0)
    return out


def load_meta(csv_path) -> dict:
    meta = Path(csv_path).with_suffix(".json")
    return json.loads(meta.read_text()) if meta.is_file() else {}


def compute(csv_path, bounds: Optional[Dict[str, float]] = None) -> dict:
    """Metrics of the run in ``csv_path`` (bounds and timing file found through its metadata JSON)."""
    csv_path = Path(csv_path)
    data = read_results(csv_path)
    meta = load_meta(csv_path)
    bounds = dict(meta.get("bounds", {}) if bounds is None else bounds)
    res: dict = {"csv": str(csv_path), "cycles": int(len(data)), "order": meta.get("order"),
                 "scenario": meta.get("scenario", {}).get("name"),
                 "controller": meta.get("fmus", {}).get("controller", {}).get("modelName")}
    res["outputs"] = {name: output_metrics(data, name) for name in OUTPUTS}
    sat: Dict[str, int] = {}
    any_sat = np.zeros(len(data), bool)
    for u in ("SOI", "FQ"):
        at = np.zeros(len(data), bool)
        for b in (f"{u}_min", f"{u}_max"):
            if b in bounds:
                at |= np.abs(np.asarray(data[u], float) - bounds[b]) <= SAT_TOL
        sat[u] = int(at.sum())
        any_sat |= at
    sat["any"] = int(any_sat.sum())
    res["saturated_cycles"] = sat
    if "status" in data.dtype.names:
        codes, counts = np.unique(np.asarray(data["status"], int), return_counts=True)
        res["status_counts"] = {str(int(c)): int(n) for c, n in zip(codes, counts)}
    if "misfire" in data.dtype.names:
        res["misfires"] = int(np.sum(np.asarray(data["misfire"]) != 0))
    timing = meta.get("files", {}).get("timing")
    tpath = csv_path.parent / timing if timing else None
    if tpath is not None and tpath.is_file():
        st = np.asarray(read_results(tpath)["solve_time"], float)
        if st.size:
            res["solve_time"] = {"mean": float(st.mean()), "median": float(np.median(st)),
                                 "p95": float(np.percentile(st, 95)), "max": float(st.max())}
    return res


def format_table(m: dict) -> str:
    """A few lines for the terminal."""
    lines = []
    for name, o in m["outputs"].items():
        unit = "CAD" if name == "CA50" else "kPa"
        settle = [s["settling_cycles"] for s in o["steps"] if s["settling_cycles"] is not None]
        lines.append(f"  {name:5s} MAE {o['mae']:.3g} {unit}, RMS {o['rms']:.3g} {unit}, max overshoot "
                     f"{o['max_overshoot_pct']:.1f} % of the step, {len(settle)} of {len(o['steps'])} steps "
                     f"settled (slowest {max(settle) if settle else '-'} cycles)")
    s = m["saturated_cycles"]
    lines.append(f"  saturated inputs: SOI {s['SOI']}, FQ {s['FQ']} cycles; status counts {m.get('status_counts', {})}")
    if "solve_time" in m:
        st = m["solve_time"]
        lines.append(f"  solve time: median {st['median'] * 1e6:.0f} us, p95 {st['p95'] * 1e6:.0f} us, "
                     f"max {st['max'] * 1e6:.0f} us")
    return "\n".join(lines)


#: a steady error at least this large [CAD, kPa] on a segment the controller deems reachable is an offset
OFFSET_BAND = {"CA50": 0.1, "IMEP": 2.0}


def steady_offsets(m: dict) -> Dict[str, List[dict]]:
    """Per output, the segments (of :func:`compute`'s) whose steady error ``ss_error`` reaches
    :data:`OFFSET_BAND` although their admissible reference ends at the target (the controller deems it
    reachable, so the error is its own, not a limit it chose); a controller that reports no admissible
    reference: every segment. Outputs without such a segment are left out."""
    out = {}
    for name in OUTPUTS:
        segs = [s for s in m["outputs"][name]["segments"] if abs(s["ss_error"]) >= OFFSET_BAND[name]
                and abs(s.get("adm_end", s["target"]) - s["target"]) <= 1e-6 * max(1.0, abs(s["target"]))]
        if segs:
            out[name] = segs
    return out
