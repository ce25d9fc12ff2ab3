"""Cycle-resolved plots of result CSVs (matplotlib, no display needed)."""
from __future__ import annotations

from pathlib import Path
from typing import Dict, Sequence, Tuple

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from cosim.loop.results import read_results  # noqa: E402

#: column -> axis label with unit
LABELS: Dict[str, str] = {
    "CA50": "CA50 [CAD aTDC]", "IMEP": "IMEP [kPa]", "T_soc": "T_soc [K]", "P_soc": "P_soc [kPa]",
    "SOC": "SOC [CAD aTDC]", "SOI": "SOI [CAD bTDC]", "FQ": "FQ [mg/cycle]",
}


def plot_cycles(csv_path, panels: Sequence[Tuple[str, ...]], png_path, title: str = "") -> Path:
    """One panel per tuple of columns, over the cycle number (column ``cycle``)."""
    data = read_results(csv_path)
    cycles = data["cycle"] if "cycle" in data.dtype.names else range(1, len(data) + 1)
    fig, axes = plt.subplots(len(panels), 1, figsize=(8, 2.2 * len(panels)), sharex=True, squeeze=False)
    for ax, columns in zip(axes[:, 0], panels):
        for column in columns:
            ax.plot(cycles, data[column], drawstyle="steps-post", label=column)
        ax.set_ylabel(LABELS.get(columns[0], columns[0]))
        ax.grid(True, alpha=0.3)
        if len(columns) > 1:
            ax.legend(loc="best", fontsize="small")
    return _finish(fig, axes[-1, 0], title, png_path)


def _finish(fig, bottom_axis, title: str, png_path) -> Path:
    """Label the cycle axis, add the title, save as PNG and close the figure."""
    bottom_axis.set_xlabel("engine cycle")
    return save_figure(fig, title, png_path)


#: height [in] kept free for a figure's title, whatever the figure's height
TITLE_MARGIN_IN = 0.4


def save_figure(fig, title: str, png_path) -> Path:
    """Add the title, save as PNG and close the figure."""
    top = 1.0
    if title:
        fig.suptitle(title, fontsize="medium", y=1.0 - TITLE_MARGIN_IN / 2 / fig.get_figheight(), va="center")
        top = 1.0 - TITLE_MARGIN_IN / fig.get_figheight()  # the panels start below the title
    fig.tight_layout(rect=(0.0, 0.0, 1.0, top))
    png_path = Path(png_path)
    png_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png_path, dpi=110)
    plt.close(fig)
    return png_path


#: (column, reference columns) per panel of the paper's figures
PAPER_PANELS = (("CA50", "CA50_ref", "CA50_adm"), ("IMEP", "IMEP_ref", "IMEP_adm"), ("SOI",), ("FQ",))
_COLORS = ("tab:blue", "tab:red", "tab:green", "tab:purple", "tab:orange", "tab:brown")


def _read_run(path):
    """A result CSV of ``run``: ValueError (one line, naming the file) for anything else."""
    try:
        data = read_results(path)
    except (IndexError, ValueError) as exc:  # a field that is not a number, ragged rows
        raise ValueError(f"{path}: not a result CSV ({type(exc).__name__}: {exc})") from None
    names = data.dtype.names or ()
    if "cycle" not in names or not any(panel[0] in names for panel in PAPER_PANELS):
        raise ValueError(f"{path}: not a result CSV: it needs a cycle column and one of "
                         f"{', '.join(p[0] for p in PAPER_PANELS)} (it has {', '.join(names) or 'no columns'})")
    if len(data) == 0:
        raise ValueError(f"{path}: a result CSV without rows (its run stopped before the first cycle): nothing to plot")
    return data


def plot_runs(csv_paths: Sequence, png_path, title: str = "", labels: Sequence[str] = (),
              bounds: Dict[str, float] = None) -> Path:
    """Closed-loop runs overlaid in the paper's layout: CA50, IMEP, SOI, FQ over the engine cycle.

    Each run is one colour; the target (``*_ref``, black dashed, from the first
    run) and each run's admissible reference (``*_adm``, dotted, where it has
    one and it differs from the target) are drawn with the outputs; the input
    panels show the input bounds (grey dash-dot) of ``bounds`` (default: the
    first run's metadata JSON).
    """
    import json

    runs = [_read_run(p) for p in csv_paths]
    labels = list(labels) or [Path(p).stem for p in csv_paths]
    if bounds is None:
        meta = Path(csv_paths[0]).with_suffix(".json")
        bounds = json.loads(meta.read_text()).get("bounds", {}) if meta.is_file() else {}
    fig, axes = plt.subplots(4, 1, figsize=(10.5, 9.5), sharex=True)
    for ax, (column, *refs) in zip(axes, PAPER_PANELS):
        if refs and refs[0] in runs[0].dtype.names:
            ax.plot(runs[0]["cycle"], runs[0][refs[0]], "k--", lw=1.2, drawstyle="steps-mid", label="target")
        for i, (data, label) in enumerate(zip(runs, labels)):
            color = _COLORS[i % len(_COLORS)]
            if column in data.dtype.names:
                ax.plot(data["cycle"], data[column], color=color, lw=max(0.8, 2.0 - 0.6 * i),
                        drawstyle="steps-mid", label=label)
            if len(refs) > 1 and refs[1] in data.dtype.names:
                # row 1 holds the controller's initial output (before any target was seen): skip it
                adm, ref = data[refs[1]][1:], data[refs[0]][1:]
                if (abs(adm - ref) > 1e-6).any():
                    ax.plot(data["cycle"][1:], adm, color=color, ls=":", lw=1.8, drawstyle="steps-mid",
                            label=f"{label} admissible ref.")
        for side in ("min", "max"):
            b = bounds.get(f"{column}_{side}")
            if b is not None and not refs:
                ax.axhline(b, color="0.4", ls="-.", lw=1.0, label="input bounds" if side == "min" else None)
        ax.set_ylabel(LABELS.get(column, column))
        ax.grid(True, alpha=0.3)
        ax.margins(y=0.08)
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small", borderaxespad=0.0)
    return _finish(fig, axes[-1], title, png_path)
