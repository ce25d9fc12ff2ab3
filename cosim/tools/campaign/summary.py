"""Statistics over the seeds and ``summary.md``."""
from __future__ import annotations

import itertools
import math
from pathlib import Path
from typing import TYPE_CHECKING, Dict, Iterable, List, Mapping, Sequence, Tuple

from cosim.tools.campaign.expand import _labels
from cosim.tools.campaign.file import Campaign
from cosim.tools.campaign.store import DONE, KEY_COLUMNS, STATUS_COLUMNS

if TYPE_CHECKING:
    from cosim.tools.campaign.response import Response

#: metrics of the box plots and the paired comparison (columns of campaign.csv)
MAIN_METRICS = ("CA50_rms", "IMEP_rms", "CA50_mae", "IMEP_mae", "CA50_max_overshoot_pct",
                "IMEP_max_overshoot_pct", "saturated_any", "misfires")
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


def _mean_response_lines(resp: Mapping[Tuple[str, str, str], "Response"]) -> List[str]:
    noisy = {k: r for k, r in resp.items() if r.noisy}
    if not noisy:
        return []
    lines = ["## Overshoot of noisy groups: the mean response", "",
             "The seeds of these groups differ (cyclic variability or measurement noise): one run's overshoot "
             "is the largest of many noisy excursions and measures the noise, so the per-seed overshoots are "
             "left out of the statistics above and the box plots. Measured instead: the overshoot of the mean "
             "response over the seeds (per-cycle mean of every seed's output, against the common target) beyond "
             "its noise band (3 standard deviations of the mean's noise, from the seeds' spread: it falls with the "
             "square root of the seed count). `campaign.csv` keeps the per-seed values.",
             "", "| scenario | grid point | controller | seeds | CA50 overshoot beyond the band [% of step] | "
             "CA50 band [CAD] | IMEP overshoot beyond the band [% of step] | IMEP band [kPa] |",
             "|---|---|---|---|---|---|---|---|"]
    for (s, p, c), r in noisy.items():
        o, band = r.mean_overshoot(), r.noise_band()
        lines.append(f"| {s} | {p or '-'} | {c} | {r.seeds} | {o['CA50']:.1f} | {band['CA50']:.3g} | "
                     f"{o['IMEP']:.1f} | {band['IMEP']:.3g} |")
    return lines + [""]


def write_summary(out: Path, camp: Campaign, rows: Sequence[Mapping[str, object]],
                  pngs: Sequence[Path] = (), resp: Mapping[Tuple[str, str, str], "Response"] = {}) -> Path:  # noqa: B006
    """DIR/summary.md: per group the statistics of every metric; paired differences per seed; the
    mean response's overshoot of noisy groups (``resp``, cosim.tools.campaign.response)."""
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
    lines += [""] + _mean_response_lines(resp) + ["## Every metric", ""]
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
