"""The campaign's figures: box plots of the main metrics and every seed's traces."""
from __future__ import annotations

from pathlib import Path
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

from cosim.tools.campaign.response import OVERSHOOT_METRICS, Response
from cosim.tools.campaign.summary import MAIN_METRICS, groups

#: y-axis label (with unit) of each main metric
METRIC_LABELS = {
    "CA50_rms": "CA50 RMS error [CAD]", "IMEP_rms": "IMEP RMS error [kPa]",
    "CA50_mae": "CA50 mean abs. error [CAD]", "IMEP_mae": "IMEP mean abs. error [kPa]",
    "CA50_max_overshoot_pct": "CA50 max overshoot\n[% of the step]",
    "IMEP_max_overshoot_pct": "IMEP max overshoot\n[% of the step]",
    "saturated_any": "saturated inputs [cycles]", "misfires": "misfires [cycles]",
}


def _safe(text: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in text).strip("_")


def plot_boxes(out: Path, rows: Sequence[Mapping[str, object]],
               resp: Mapping[Tuple[str, str, str], Response]) -> Optional[Path]:
    """DIR/boxplots.png: one panel per main metric, one box per scenario/point/controller; the
    overshoot of a noisy group is its mean response's (a marker, cosim.tools.campaign.response)."""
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
        if m in OVERSHOOT_METRICS:
            means = [(i, resp[k].mean_overshoot()[m.split("_")[0]]) for i, k in enumerate(g, 1)
                     if k in resp and resp[k].noisy]
            if means:
                ax.plot([i for i, _ in means], [v for _, v in means], "D", color="C3",
                        label="noisy seeds: overshoot of their mean response beyond its noise band")
                ax.legend(fontsize=7, loc="best")
        ax.set_xticks(range(1, len(labels) + 1))
        ax.set_xticklabels(labels, fontsize=7)
        ax.set_ylabel(METRIC_LABELS.get(m, m), fontsize=8)
        ax.grid(alpha=0.3)
    return save_figure(fig, "Per-seed metrics (box: p25-p75, line: median, whiskers: p5-p95)",
                       Path(out) / "boxplots.png")


def plot_traces(out: Path, resp: Mapping[Tuple[str, str, str], Response]) -> List[Path]:
    """One PNG per scenario (x grid point): CA50 and IMEP of every seed, thin; the per-cycle
    median over the seeds bold; the target dashed; one column per controller."""
    import numpy as np

    from cosim.tools.plotting import LABELS, _finish, plt

    by: Dict[Tuple[str, str], Dict[str, Response]] = {}
    for (scen, point, ctrl), r in resp.items():
        by.setdefault((scen, point), {})[ctrl] = r
    pngs = []
    for (scen, point), ctrls in by.items():
        fig, axes = plt.subplots(2, len(ctrls), figsize=(5.0 * len(ctrls), 6.0), squeeze=False, sharey="row")
        for col, (ctrl, r) in enumerate(ctrls.items()):
            for row, y in enumerate(("CA50", "IMEP")):
                ax = axes[row, col]
                for trace in r.stack[y]:
                    ax.plot(r.cycle, trace, color="0.6", lw=0.5, alpha=0.5)
                ax.plot(r.cycle, np.median(r.stack[y], axis=0), color="C0", lw=2.0,
                        label=f"median of {r.seeds} seeds")
                ax.plot(r.cycle, r.target[y], "k--", lw=1.0, label="target")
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
