"""Cycle-resolved plots of result CSVs (matplotlib, no display needed)."""
from __future__ import annotations

from pathlib import Path
from typing import Dict, Sequence, Tuple

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from fmpy.util import read_csv  # noqa: E402

#: column -> axis label with unit
LABELS: Dict[str, str] = {
    "CA50": "CA50 [CAD aTDC]", "IMEP": "IMEP [kPa]", "T_soc": "T_soc [K]", "P_soc": "P_soc [kPa]",
    "SOC": "SOC [CAD aTDC]", "SOI": "SOI [CAD bTDC]", "FQ": "FQ [mg/cycle]",
}


def plot_cycles(csv_path, panels: Sequence[Tuple[str, ...]], png_path, title: str = "") -> Path:
    """One panel per tuple of columns, over the cycle number (column ``cycle``)."""
    data = read_csv(str(csv_path))
    cycles = data["cycle"] if "cycle" in data.dtype.names else range(1, len(data) + 1)
    fig, axes = plt.subplots(len(panels), 1, figsize=(8, 2.2 * len(panels)), sharex=True, squeeze=False)
    for ax, columns in zip(axes[:, 0], panels):
        for column in columns:
            ax.plot(cycles, data[column], drawstyle="steps-post", label=column)
        ax.set_ylabel(LABELS.get(columns[0], columns[0]))
        ax.grid(True, alpha=0.3)
        if len(columns) > 1:
            ax.legend(loc="best", fontsize="small")
    axes[-1, 0].set_xlabel("engine cycle")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    png_path = Path(png_path)
    png_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png_path, dpi=110)
    plt.close(fig)
    return png_path
