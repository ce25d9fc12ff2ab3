"""Campaign figures and summary: titles clear of the panels, units on every axis, overshoot under noise."""
from __future__ import annotations

import numpy as np
import pytest

from cosim.tools import plotting
from cosim.tools.campaign import figures
from cosim.tools.campaign.response import Response, without_noisy_overshoot
from cosim.tools.campaign.summary import MAIN_METRICS


def _group(seeds: int, noise: float, n: int = 120, seed: int = 0) -> Response:
    """A step response (CA50 5 -> 9 CAD at cycle 40, first order, no overshoot of its own; IMEP
    600 kPa) of ``seeds`` seeds with white noise of std ``noise`` CAD and 10 * ``noise`` kPa."""
    rng = np.random.default_rng(seed)
    k = np.arange(1, n + 1)
    ref = np.where(k < 40, 5.0, 9.0)
    clean = np.where(k < 40, 5.0, 9.0 - 4.0 * 0.5 ** (k - 40))
    ca = clean + rng.normal(0, noise, (seeds, n))
    im = 600.0 + rng.normal(0, 10 * noise, (seeds, n))
    return Response(k.astype(float), {"CA50": ref, "IMEP": np.full(n, 600.0)}, {"CA50": ca, "IMEP": im})


def _rows(groups):
    """campaign.csv rows: one per (scenario, controller, value of every main metric)."""
    return [{"job": f"j{i}", "scenario": s, "point": "", "controller": c, "seed": i, "status": "completed",
             **{m: v for m in MAIN_METRICS}} for i, (s, c, v) in enumerate(groups)]


@pytest.fixture
def drawn(monkeypatch, tmp_path):
    """The figures save_figure wrote, kept open (drawn, laid out) instead of closed."""
    figs = []
    monkeypatch.setattr(plotting.plt, "close", figs.append)
    yield figs
    monkeypatch.undo()
    for f in figs:
        plotting.plt.close(f)


def test_box_plot_title_clears_the_first_panel_and_every_axis_has_a_unit(drawn, tmp_path):
    rows = _rows([("fig5a", c, float(v)) for c in ("PSSC", "DSMC") for v in range(5)])
    figures.plot_boxes(tmp_path, rows, {})
    (fig,) = drawn
    renderer = fig.canvas.get_renderer()
    (suptitle,) = [t for t in fig.texts if t.get_text() == fig.get_suptitle() != ""]
    title = suptitle.get_window_extent(renderer)
    for ax in fig.axes:
        assert ax.get_tightbbox(renderer).y1 <= title.y0, ax.get_ylabel()
        assert "[" in ax.get_ylabel() and ax.get_ylabel().rstrip().endswith("]"), ax.get_ylabel()


def test_noisy_seeds_overshoot_is_the_mean_responses_beyond_its_noise_band():
    """Per-seed overshoot of a noisy first-order step: the noise's (far above 0); the mean response
    over 100 seeds beyond its band: 0, as the noise-free response. Seeds that agree: not noisy."""
    noisy = _group(100, 1.0)
    assert noisy.noisy and not _group(3, 0.0).noisy
    single = Response(noisy.cycle, noisy.target, {o: s[:1] for o, s in noisy.stack.items()})
    assert single.mean_overshoot()["CA50"] > 50.0                 # one seed: the noise's excursion
    band = noisy.noise_band()
    assert band["CA50"] == pytest.approx(3 * 1.0 / 10, rel=0.1) and band["IMEP"] == pytest.approx(3.0, rel=0.1)
    assert noisy.mean_overshoot() == {"CA50": 0.0, "IMEP": 0.0}
    # a real overshoot (20 % of the step) stands out of the band
    bump = Response(noisy.cycle, noisy.target, {"CA50": noisy.stack["CA50"] + 0.8 * (noisy.cycle == 60),
                                                "IMEP": noisy.stack["IMEP"]})
    assert bump.mean_overshoot()["CA50"] == pytest.approx(20.0 - 100 * band["CA50"] / 4.0, abs=4.0)


def test_noisy_groups_leave_their_per_seed_overshoot_out():
    rows = _rows([("fig5a", "PSSC", 300.0), ("fig5a", "PSSC", 500.0), ("fig2", "PSSC", 4.0)])
    resp = {("fig5a", "", "PSSC"): _group(2, 1.0), ("fig2", "", "PSSC"): _group(1, 0.0)}
    shown = without_noisy_overshoot(rows, resp)
    assert [r["CA50_max_overshoot_pct"] for r in shown] == [None, None, 4.0]
    assert [r["CA50_rms"] for r in shown] == [300.0, 500.0, 4.0]   # other metrics stay
    assert rows[0]["CA50_max_overshoot_pct"] == 300.0               # campaign.csv's rows unchanged
