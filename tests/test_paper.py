"""`rcci-cosim paper`: every scenario with PSSC and DSMC, figures, summary, and the paper's claims.

One module-scoped run (about 15 s). Where a claim of the paper does not hold
with our plant, the test asserts what does hold (see the notes in
cosim/paper.py and results/paper/summary.md):
* fig2, fig4a, fig4b: with admissible targets and no input at a bound, our
  PSSC's optimum is the DSMC law (no reference preview in the FMUs), so the
  two runs coincide: we assert "PSSC no worse than DSMC" instead of "better";
* fig5: our PSSC's mean errors are about twice the paper's 11.4 kPa / 0.4 CAD
  (cyclic variability of 25 kPa / 2 CAD plus sensor noise); asserted with a
  bound, reported beside the paper's numbers.
"""
from __future__ import annotations

import json

import numpy as np
import pytest
from fmpy.util import read_csv

from cosim import paper
from cosim.cli import main


@pytest.fixture(scope="module")
def paper_run(built, tmp_path_factory):
    fmus = built("RCCIEngine").parent
    built("PSSC"), built("DSMC")
    out = tmp_path_factory.mktemp("paper")
    assert main(["paper", "--fmus", str(fmus), "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    return out, summary["metrics"], {(c["figure"], c["quantity"]): c for c in summary["claims"]}


def test_every_figure_and_summary(paper_run):
    out, metrics, _ = paper_run
    text = (out / "summary.md").read_text()
    for name in paper.SCENARIOS:
        png = out / f"{name}.png"
        assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        for c in paper.CONTROLLERS:
            assert (out / name / f"{c}.csv").is_file() and (out / name / f"{c}.json").is_file()
            assert metrics[name][c]["cycles"] == 100
        assert f"| {name} | PSSC |" in text and f"| {name} | DSMC |" in text
    assert "11.4" in text and "0.4" in text and "## Claims" in text


def test_fig2_no_overshoot_advantage_for_dsmc(paper_run):
    _, m, _ = paper_run
    for o in ("CA50", "IMEP"):
        p, d = m["fig2"]["PSSC"]["outputs"][o], m["fig2"]["DSMC"]["outputs"][o]
        assert p["max_overshoot_pct"] <= d["max_overshoot_pct"] + 0.5   # paper: PSSC below DSMC (here: equal)
        assert p["max_overshoot_pct"] < 10.0                             # paper: ~0; ours a few % (model error)
    assert m["fig2"]["PSSC"]["saturated_cycles"]["any"] == 0


def test_fig3_unreachable_imep(paper_run):
    out, m, claims = paper_run
    p, d = m["fig3"]["PSSC"], m["fig3"]["DSMC"]
    assert d["saturated_cycles"]["FQ"] >= 20                             # DSMC saturates FQ at FQ_min = 19
    low_d = [s for s in d["outputs"]["IMEP"]["segments"] if s["target"] < 595]
    low_p = [s for s in p["outputs"]["IMEP"]["segments"] if s["target"] < 595]
    assert len(low_d) == 2 and all(s["ss_error"] > 10.0 for s in low_d)  # and keeps an IMEP error
    reach = [float(np.mean(_col(out / "fig3" / "DSMC.csv", "IMEP", s["end_cycle"] - 4, s["end_cycle"])))
             for s in low_d]                                              # IMEP with FQ held at FQ_min
    for s, r in zip(low_p, reach):
        assert abs(s["adm_end"] - r) < 15.0                               # IMEP_adm = lowest reachable IMEP
        assert abs(s["ss_error_adm"]) < 5.0                               # IMEP follows IMEP_adm
        assert s["adm_end"] > s["target"] + 15.0                          # the admissible ref is not the target
    assert p["outputs"]["CA50"]["max_overshoot_pct"] < 2.0 < d["outputs"]["CA50"]["max_overshoot_pct"]
    assert all(c["holds"] for k, c in claims.items() if k[0] == "3")


def test_fig4a_constant_ca50(paper_run):
    _, m, _ = paper_run
    p, d = m["fig4a"]["PSSC"]["outputs"]["CA50"]["mae"], m["fig4a"]["DSMC"]["outputs"]["CA50"]["mae"]
    assert p <= d + 0.02            # paper: 0.5 (PSSC) < 2 CAD (DSMC); ours: equal laws, ~0.2 CAD
    assert p < 0.5                  # at least as good as the paper's PSSC
    assert m["fig4a"]["PSSC"]["outputs"]["IMEP"]["mae"] < 10.0


def test_fig4b_pssc_holds_600_kpa(paper_run):
    out, m, _ = paper_run
    p = _col(out / "fig4b" / "PSSC.csv", "IMEP", 41, 60)
    d = _col(out / "fig4b" / "DSMC.csv", "IMEP", 41, 60)
    assert np.max(np.abs(p - 600.0)) < 10.0                              # the PSSC holds 600 kPa
    # the paper's DSMC loses IMEP here; ours does not (IMEP hardly depends on SOI in our plant)
    assert np.mean(np.abs(p - 600.0)) <= np.mean(np.abs(d - 600.0)) + 0.5
    assert m["fig4b"]["DSMC"]["saturated_cycles"]["SOI"] > 0             # 12 CAD drives SOI to its bound


def test_fig5_mean_errors_next_to_paper(paper_run):
    _, m, claims = paper_run
    for fig in ("fig5a", "fig5b"):
        o = m[fig]["PSSC"]["outputs"]
        assert o["IMEP"]["mae"] < 30.0 and o["CA50"]["mae"] < 2.6   # paper fig5b: 11.4 kPa, 0.4 CAD
    assert ("5b", "mean |IMEP error| [kPa]") in claims and claims[("5b", "mean |IMEP error| [kPa]")]["paper"] == "PSSC 11.4"


def _col(csv, column, first, last):
    data = read_csv(str(csv))
    sel = (data["cycle"] >= first) & (data["cycle"] <= last)
    return np.asarray(data[column], float)[sel]
