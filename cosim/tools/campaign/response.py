"""Per group of a campaign (scenario, grid point, controller): the seeds' responses and their mean.

Under cyclic variability or measurement noise a single run's overshoot measures the noise (the
largest of many noisy excursions: hundreds of % of a step), not the controller. A group is
**noisy** when its seeds' CA50 or IMEP traces differ (the seed changes the realisation); its
overshoot is then measured on the **mean response** over the seeds (the per-cycle mean of every
seed's output, against the common target), whose noise shrinks with the square root of the seed
count, and the per-seed overshoots are left out of the figures and statistics. A group whose seeds
agree (no noise) keeps its per-seed overshoot, equal for every seed.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Sequence, Tuple

import numpy as np

from cosim.loop.metrics import OUTPUTS, MetricsStream
from cosim.tools.campaign.expand import Job
from cosim.tools.campaign.store import is_done, job_csv

#: seeds whose traces differ by at most this (relative to the trace's scale) agree: rounding
AGREE_REL = 1e-9
#: the noise band of a mean response, in standard deviations of its noise
NOISE_BAND_STD = 3.0
#: the main metrics a noisy group does not report per seed (MAIN_METRICS of summary.py)
OVERSHOOT_METRICS = tuple(f"{o}_max_overshoot_pct" for o in OUTPUTS)


@dataclass
class Response:
    """The completed seeds of one group: cycle numbers, targets and one row of ``stack[y]`` per seed."""

    cycle: np.ndarray
    target: Dict[str, np.ndarray]
    stack: Dict[str, np.ndarray]

    @property
    def seeds(self) -> int:
        return len(next(iter(self.stack.values())))

    @property
    def noisy(self) -> bool:
        return any(np.ptp(s, axis=0).max() > AGREE_REL * max(1.0, np.abs(s).max()) for s in self.stack.values())

    def noise_band(self) -> Dict[str, float]:
        """Per output: NOISE_BAND_STD standard deviations of the mean response's noise, in the output's
        unit: the seeds' spread (RMS over the cycles of the per-cycle std, ddof 1) / sqrt(seeds)."""
        if self.seeds < 2:
            return {o: 0.0 for o in OUTPUTS}
        return {o: NOISE_BAND_STD * float(np.sqrt(np.mean(np.var(s, axis=0, ddof=1)) / self.seeds))
                for o, s in self.stack.items()}

    def mean_overshoot(self) -> Dict[str, float]:
        """Largest overshoot [% of the step] of the mean response beyond its noise band, per output: for
        each step of cosim.loop.metrics, max(0, excursion beyond the target - band) / step."""
        names = [f"{o}_ref" for o in OUTPUTS] + list(OUTPUTS)
        rows = np.column_stack([self.target[o] for o in OUTPUTS] + [self.stack[o].mean(axis=0) for o in OUTPUTS])
        stream = MetricsStream(names)
        stream.add_rows(rows)
        m = stream.result("mean response", {})
        band = self.noise_band()
        out = {}
        for o in OUTPUTS:
            beyond = [max(0.0, st["overshoot_pct"] / 100 * abs(st["to"] - st["from"]) - band[o])
                      / abs(st["to"] - st["from"]) * 100 for st in m["outputs"][o]["steps"] if st["to"] != st["from"]]
            out[o] = max(beyond, default=0.0)
        return out


def responses(out: Path, jobs: Sequence[Job]) -> Dict[Tuple[str, str, str], Response]:
    """(scenario, point, controller) -> :class:`Response` of its completed jobs (over their common cycles)."""
    from cosim.loop.results import read_results

    paths: Dict[Tuple[str, str, str], List[Path]] = {}
    for j in jobs:
        p = job_csv(out, j) if is_done(out, j) else None
        if p is not None:
            paths.setdefault((j.scenario, j.point_label, j.controller), []).append(p)
    found = {}
    for key, ps in paths.items():
        data = [read_results(p) for p in ps]
        n = min(len(d) for d in data)
        if n == 0:
            continue
        found[key] = Response(data[0]["cycle"][:n], {o: data[0][f"{o}_ref"][:n] for o in OUTPUTS},
                              {o: np.vstack([d[o][:n] for d in data]) for o in OUTPUTS})
    return found


def without_noisy_overshoot(rows: Sequence[dict], resp: Dict[Tuple[str, str, str], Response]) -> List[dict]:
    """``rows`` (campaign.csv's) with the per-seed overshoots of noisy groups left out (None)."""
    noisy = {k for k, r in resp.items() if r.noisy}
    return [{**r, **{m: None for m in OVERSHOOT_METRICS if m in r}}
            if (r["scenario"], r["point"], r["controller"]) in noisy else r for r in rows]
