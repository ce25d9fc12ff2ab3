"""Tracking metrics of one co-simulation run, computed while its rows stream (:class:`MetricsStream`,
fed by the master) or from its CSV and metadata JSON (:func:`compute`), in chunks: the memory
does not grow with the run's length.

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
``solve_time`` statistics [s] (from the timing CSV; median and p95 within 0.1 %,
:class:`SolveTimes`), ``misfires``.
"""
from __future__ import annotations

import json
from pathlib import Path
from itertools import islice
from typing import Dict, List, Mapping, Optional, Sequence

import numpy as np

OUTPUTS = ("CA50", "IMEP")
SETTLE_ABS = {"CA50": 0.25, "IMEP": 5.0}  # CAD, kPa
SAT_TOL = 1e-6
TAIL_MAX = 10  # cycles of a segment's steady-state error, at most
CHUNK_ROWS = 1024  # rows processed at once (bounded memory)
BIN_RATIO = 1.001  # width of a solve-time histogram bin (SolveTimes)
_LOG_BIN = float(np.log(BIN_RATIO))
_NONPOSITIVE_BIN = -(2 ** 62)  # the bin of solve times <= 0


class _Sum:
    """A running sum of chunk sums with Neumaier compensation (error independent of the run's length)."""

    def __init__(self):
        self.total, self.comp = 0.0, 0.0

    def add(self, x: float) -> None:
        t = self.total + x
        self.comp += (self.total - t) + x if abs(self.total) >= abs(x) else (x - t) + self.total
        self.total = t

    @property
    def value(self) -> float:
        return self.total + self.comp


class _Segment:
    """One constant-target segment of one output, filled chunk by chunk; ``before`` is the value the
    output steps from (the previous target, or the first measured value for the first segment)."""

    def __init__(self, start: int, target: float, before: float, is_step: bool, band_abs: float, adm: bool):
        self.start, self.target, self.before, self.is_step = start, target, before, is_step
        self.delta = target - before
        self.band = max(0.05 * abs(self.delta), band_abs)
        self.n, self.abs_e = 0, _Sum()
        self.tail_e = np.empty(0)
        self.tail_adm = np.empty(0) if adm else None
        self.adm_end = None
        self.max_excursion = -np.inf
        self.last_outside = -1  # index in the segment of the last cycle outside the band
        self.ends_inside = False

    def add(self, y, e, e_adm, adm) -> None:
        self.abs_e.add(float(np.sum(np.abs(e))))
        self.tail_e = np.concatenate((self.tail_e, e[-TAIL_MAX:]))[-TAIL_MAX:]
        if e_adm is not None:
            self.tail_adm = np.concatenate((self.tail_adm, e_adm[-TAIL_MAX:]))[-TAIL_MAX:]
            self.adm_end = float(adm[-1])
        if self.is_step:
            self.max_excursion = max(self.max_excursion, float(np.max((y - self.target) * np.sign(self.delta))))
            inside = np.abs(y - self.target) <= self.band
            outside = np.flatnonzero(~inside)
            if outside.size:
                self.last_outside = self.n + int(outside[-1])
            self.ends_inside = bool(inside[-1])
        self.n += len(y)

    def close(self, steps: list, segs: list) -> None:
        end = self.start + self.n
        n_tail = max(1, min(TAIL_MAX, self.n // 3))
        seg = {"cycle": self.start + 1, "end_cycle": end, "target": self.target,
               "ss_error": float(np.mean(self.tail_e[-n_tail:])), "mae": self.abs_e.value / self.n}
        if self.tail_adm is not None:
            seg["adm_end"] = self.adm_end
            seg["ss_error_adm"] = float(np.mean(self.tail_adm[-n_tail:]))
        segs.append(seg)
        if self.is_step:
            d = abs(self.delta)
            overshoot = max(0.0, self.max_excursion) / d * 100.0 if d != 0 else 0.0
            settling = (self.last_outside + 1) if self.ends_inside else None
            steps.append({"cycle": self.start + 1, "from": self.before, "to": self.target,
                          "overshoot_pct": overshoot, "settling_cycles": settling, "band": self.band})


class _Output:
    """The metrics of one output (module docstring), from chunks of (y, target, admissible reference)."""

    def __init__(self, name: str, has_adm: bool):
        self.name, self.has_adm, self.band_abs = name, has_adm, SETTLE_ABS[name]
        self.n, self.max_abs = 0, 0.0
        self.abs_e, self.sq_e, self.abs_adm, self.sq_adm = _Sum(), _Sum(), _Sum(), _Sum()
        self.seg: Optional[_Segment] = None
        self.steps: list = []
        self.segs: list = []

    def add(self, y, r, adm) -> None:
        e = y - r
        e_adm = y - adm if adm is not None else None
        self.abs_e.add(float(np.sum(np.abs(e))))
        self.sq_e.add(float(np.sum(e ** 2)))
        self.max_abs = max(self.max_abs, float(np.max(np.abs(e))))
        if e_adm is not None:
            self.abs_adm.add(float(np.sum(np.abs(e_adm))))
            self.sq_adm.add(float(np.sum(e_adm ** 2)))
        cuts = np.flatnonzero(np.diff(r) != 0) + 1
        for a, b in zip(np.r_[0, cuts].tolist(), np.r_[cuts, len(r)].tolist()):
            target = float(r[a])
            if self.seg is None:
                before = float(y[0])
                self.seg = _Segment(0, target, before, abs(target - before) > self.band_abs, self.band_abs,
                                    self.has_adm)
            elif a > 0 or target != self.seg.target:
                self.seg.close(self.steps, self.segs)
                self.seg = _Segment(self.n + a, target, self.seg.target, True, self.band_abs, self.has_adm)
            part = slice(a, b)
            self.seg.add(y[part], e[part], None if e_adm is None else e_adm[part], None if adm is None else adm[part])
        self.n += len(y)

    def result(self) -> dict:
        if self.seg is not None:
            self.seg.close(self.steps, self.segs)
            self.seg = None
        out = {"mae": self.abs_e.value / self.n, "rms": float(np.sqrt(self.sq_e.value / self.n)),
               "max_abs": self.max_abs}
        if self.has_adm:
            out["mae_adm"] = self.abs_adm.value / self.n
            out["rms_adm"] = float(np.sqrt(self.sq_adm.value / self.n))
        out["steps"] = self.steps
        out["segments"] = self.segs
        out["max_overshoot_pct"] = max((st["overshoot_pct"] for st in self.steps), default=0.0)
        return out


class SolveTimes:
    """Mean, median, p95 and max of solve times [s] in memory independent of their number.

    Mean and max are exact. Median and p95 (linear interpolation between ranks, as
    ``numpy.percentile``) are taken from a histogram of log-spaced bins of relative width
    ``BIN_RATIO - 1`` (0.1 %), each bin represented by the mean of its values: exact where
    a bin holds one distinct value, else within 0.1 %."""

    def __init__(self):
        self.n, self.total, self.max = 0, _Sum(), -np.inf
        self.bins: Dict[int, list] = {}  # bin -> [count, sum]

    def add(self, values) -> None:
        v = np.asarray(values, float)
        if not v.size:
            return
        self.n += v.size
        self.total.add(float(np.sum(v)))
        self.max = max(self.max, float(np.max(v)))
        with np.errstate(divide="ignore", invalid="ignore"):
            keys = np.where(v > 0, np.floor(np.log(np.where(v > 0, v, 1.0)) / _LOG_BIN), _NONPOSITIVE_BIN)
        order = np.argsort(keys, kind="stable")
        keys, v = keys[order].astype(np.int64), v[order]
        uniq, first, counts = np.unique(keys, return_index=True, return_counts=True)
        sums = np.add.reduceat(v, first)
        for key, c, s in zip(uniq.tolist(), counts.tolist(), sums.tolist()):
            b = self.bins.setdefault(key, [0, 0.0])
            b[0] += c
            b[1] += s

    def _at_rank(self, keys, cum, i: int) -> float:
        j = int(np.searchsorted(cum, i, side="right"))
        count, total = self.bins[keys[j]]
        return total / count

    def result(self) -> dict:
        keys = sorted(self.bins)
        cum = np.cumsum([self.bins[k][0] for k in keys])

        def percentile(q: float) -> float:
            pos = q / 100.0 * (self.n - 1)
            lo = int(np.floor(pos))
            v_lo = self._at_rank(keys, cum, lo)
            if lo + 1 >= self.n:
                return v_lo
            return v_lo + (self._at_rank(keys, cum, lo + 1) - v_lo) * (pos - lo)

        return {"mean": self.total.value / self.n, "median": percentile(50.0), "p95": percentile(95.0),
                "max": self.max}


class MetricsStream:
    """The metrics of one run (module docstring), fed its rows while they are written.

    ``columns``: the names of a row's values (a result CSV's columns); rows are
    buffered and processed in chunks of ``CHUNK_ROWS``, so the memory does not grow
    with the run's length. :meth:`result` gives what :func:`compute` gives."""

    def __init__(self, columns: Sequence[str], bounds: Optional[Mapping[str, float]] = None):
        self.index = {c: i for i, c in enumerate(columns)}
        self.bounds = dict(bounds or {})
        self.outputs = {name: _Output(name, f"{name}_adm" in self.index) for name in OUTPUTS}
        self.n = 0
        self.saturated = {"SOI": 0, "FQ": 0, "any": 0}
        self.status: Dict[int, int] = {}
        self.misfires = 0
        self.solve_times = SolveTimes()
        self._rows: list = []
        self._times: list = []

    def row(self, values: Sequence[object]) -> None:
        self._rows.append(values)
        if len(self._rows) >= CHUNK_ROWS:
            self._flush()

    def solve_time(self, seconds: float) -> None:
        self._times.append(seconds)
        if len(self._times) >= CHUNK_ROWS:
            self.solve_times.add(self._times)
            self._times = []

    def add_rows(self, rows: np.ndarray) -> None:
        """A chunk of rows: 2-D array, one column per name of ``columns``."""
        if not len(rows):
            return
        col = self.index
        for name, out in self.outputs.items():
            adm = rows[:, col[f"{name}_adm"]] if out.has_adm else None
            out.add(rows[:, col[name]], rows[:, col[f"{name}_ref"]], adm)
        any_sat = np.zeros(len(rows), bool)
        for u in ("SOI", "FQ"):
            at = np.zeros(len(rows), bool)
            for b in (f"{u}_min", f"{u}_max"):
                if b in self.bounds:
                    at |= np.abs(rows[:, col[u]] - self.bounds[b]) <= SAT_TOL
            self.saturated[u] += int(at.sum())
            any_sat |= at
        self.saturated["any"] += int(any_sat.sum())
        if "status" in col:
            codes, counts = np.unique(rows[:, col["status"]].astype(int), return_counts=True)
            for c, n in zip(codes.tolist(), counts.tolist()):
                self.status[c] = self.status.get(c, 0) + n
        if "misfire" in col:
            self.misfires += int(np.count_nonzero(rows[:, col["misfire"]]))
        self.n += len(rows)

    def _flush(self) -> None:
        if self._rows:
            self.add_rows(np.array(self._rows, dtype=float))
            self._rows = []
        if self._times:
            self.solve_times.add(self._times)
            self._times = []

    def result(self, csv, meta: Mapping[str, object]) -> dict:
        """The metrics; ``meta`` is the run's metadata (order, scenario, controller)."""
        self._flush()
        if not self.n:
            raise ValueError(f"{csv}: no cycles to measure")
        res: dict = {"csv": str(csv), "cycles": self.n, "order": meta.get("order"),
                     "scenario": meta.get("scenario", {}).get("name"),
                     "controller": meta.get("fmus", {}).get("controller", {}).get("modelName")}
        res["outputs"] = {name: out.result() for name, out in self.outputs.items()}
        res["saturated_cycles"] = dict(self.saturated)
        if "status" in self.index:
            res["status_counts"] = {str(c): self.status[c] for c in sorted(self.status)}
        if "misfire" in self.index:
            res["misfires"] = self.misfires
        if self.solve_times.n:
            res["solve_time"] = self.solve_times.result()
        return res


def load_meta(csv_path) -> dict:
    meta = Path(csv_path).with_suffix(".json")
    return json.loads(meta.read_text()) if meta.is_file() else {}


def _csv_chunks(path: Path):
    """(column names, iterator of 2-D float chunks of at most CHUNK_ROWS rows) of a result CSV."""
    f = open(path, encoding="utf-8")
    names = [n.strip().strip('"') for n in f.readline().rstrip("\n").split(",")]

    def chunks():
        with f:
            while True:
                lines = list(islice(f, CHUNK_ROWS))
                if not lines:
                    return
                yield np.loadtxt(lines, delimiter=",", dtype=np.float64, ndmin=2)

    return names, chunks()


def compute(csv_path, bounds: Optional[Dict[str, float]] = None) -> dict:
    """Metrics of the run in ``csv_path`` (bounds and timing file found through its metadata JSON),
    read in chunks: the memory does not grow with the file's length."""
    csv_path = Path(csv_path)
    meta = load_meta(csv_path)
    names, chunks = _csv_chunks(csv_path)
    stream = MetricsStream(names, meta.get("bounds", {}) if bounds is None else bounds)
    for chunk in chunks:
        stream.add_rows(chunk)
    timing = meta.get("files", {}).get("timing")
    tpath = csv_path.parent / timing if timing else None
    if tpath is not None and tpath.is_file():
        t_names, t_chunks = _csv_chunks(tpath)
        for chunk in t_chunks:
            stream.solve_times.add(chunk[:, t_names.index("solve_time")])
    return stream.result(csv_path, meta)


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


def run_offset_free(meta_path, controller) -> Optional[bool]:
    """The controller parameter ``offset_free`` of a run: the value its metadata ``meta_path`` records as set,
    else the start value of the ``controller`` FMU; None for a controller without that parameter."""
    from cosim.fmi.fmu_io import read_description

    value = json.loads(Path(meta_path).read_text())["parameters"]["controller"].get("offset_free")
    if value is None:
        value = {v.name: v.start for v in read_description(controller).modelVariables}.get("offset_free")
    return None if value is None else str(value).lower() in ("true", "1")


def offset_note(m: dict, offset_free: Optional[bool]) -> str:
    """Why a run of a controller without a disturbance estimate (``offset_free`` False: the paper's PSSC and
    DSMC) ends with steady offsets on targets it deems reachable (:func:`steady_offsets` of the metrics ``m``),
    and what removes them; '' if there are none or ``offset_free`` is not False."""
    offsets = steady_offsets(m)
    if not offsets or offset_free is not False:
        return ""
    units = {"CA50": "CAD", "IMEP": "kPa"}
    found = "; ".join(f"{name} " + ", ".join(f"{s['ss_error']:+.2f} (cycles {s['cycle']}-{s['end_cycle']})"
                                             for s in segs) + f" {units[name]}" for name, segs in offsets.items())
    return (f"note: steady offsets on targets the controller deems reachable: {found}. This controller "
            "has no disturbance estimate (offset_free off, as the paper's PSSC), so the error of its linear "
            "design model on the nonlinear plant stays as a steady offset (the paper's Fig. 2 shows it too). "
            "The PSSC+ (--controller PSSC+: offset-free filter and the plant's steady-state map) removes it on "
            "every reachable target; a target the plant cannot reach stays out of reach (see the scenario's "
            "description).")
