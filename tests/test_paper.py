"""`rcci-cosim paper`: every scenario with PSSC, DSMC and PSSC+, figures, summary, the paper's claims and
the PSSC+'s measurements, asserted as numbers (one module-scoped run, about 30 s).

All three controllers get the reference preview (our master sets ``preview`` to the horizon). What the
algebra predicts and the runs show (fmu_controller/pssc.py "Preview"):
* where nothing binds the paper PSSC's command is the DSMC's with preview (Eq. 7 as printed): fig2 and
  fig4a give the same errors to rounding, so "PSSC better than DSMC" is asserted as "equal";
* the PSSC+ (preview, tracking and input-move cost, offset-free filter) removes the steady-state offsets:
  >= 10 % below the DSMC's mean error, steady state < 0.05 CAD / 1 kPa where the target is reachable;
* the paper's laws do not move their inputs before a reachable step (a relative-degree-one loop follows
  it in the cycle it happens); the PSSC+'s input-move cost makes it start 2-3 cycles early (a small
  share of its input change: 0.3-0.4 %); with the steady-state map (the model's error at each load, and
  its lag) its fig4a overshoot falls from 30 % to 5.5 %, below the DSMC's 7.1 %;
* fig5 (variability on, noise-aware filter): mean errors within 10 % of the ideal open loop.
"""
from __future__ import annotations

import json

import numpy as np
import pytest
from fmpy.util import read_csv

from cosim.tools import paper
from cosim.tools.build import OUR_CONTROLLERS
from cosim.cli.main import main

OUTS = ("CA50", "IMEP")


@pytest.fixture(scope="module")
def paper_run(built, tmp_path_factory):
    fmus = built("RCCIEngine").parent
    built("PSSC"), built("DSMC"), built("PSSCplus")
    out = tmp_path_factory.mktemp("paper")
    assert main(["paper", "--fmus", str(fmus), "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    return out, summary["metrics"], {(c["figure"], c["quantity"]): c for c in summary["claims"]}


def mae(m, fig, ctrl, o):
    return m[fig][ctrl]["outputs"][o]["mae"]


def test_every_figure_and_run(paper_run):
    out, metrics, claims = paper_run
    assert paper.CONTROLLERS == ("PSSC", "DSMC", "PSSC+")
    for name in paper.SCENARIOS:
        png = out / f"{name}.png"
        assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        for c in paper.CONTROLLERS:
            stem = OUR_CONTROLLERS[c]                                         # the model's name, as `run` writes it
            assert (out / name / f"{stem}.csv").is_file() and (out / name / f"{stem}.json").is_file()
            assert not (out / name / f"{c}.csv").exists() or c == stem
            assert metrics[name][c]["cycles"] == 100
            meta = json.loads((out / name / f"{stem}.json").read_text())
            assert meta["parameters"]["controller"]["preview"] == 5          # the horizon, set by the plan
    # the summary's claim rows carry the runs' numbers
    c = claims[("5b", "mean |IMEP error| [kPa]")]
    assert c["PSSC"] == mae(metrics, "fig5b", "PSSC", "IMEP") and c["PSSCplus"] == mae(metrics, "fig5b", "PSSC+", "IMEP")
    assert c["holds"] == (c["PSSC"] <= 11.4 * 1.5)


@pytest.mark.parametrize("fig", ["fig2", "fig4a"])
def test_paper_pssc_with_preview_equals_the_dsmc_with_preview(paper_run, fig):
    _, m, _ = paper_run
    for o in OUTS:
        assert mae(m, fig, "PSSC", o) == pytest.approx(mae(m, fig, "DSMC", o), abs=1e-4)
        p, d = m[fig]["PSSC"]["outputs"][o], m[fig]["DSMC"]["outputs"][o]
        assert p["max_overshoot_pct"] == pytest.approx(d["max_overshoot_pct"], abs=0.05)
    assert m[fig]["PSSC"]["saturated_cycles"]["any"] == 0


@pytest.mark.parametrize("fig", ["fig2", "fig4a"])
def test_pssc_plus_beats_the_dsmc_with_preview(paper_run, fig):
    _, m, claims = paper_run
    gain = {o: 1.0 - mae(m, fig, "PSSC+", o) / mae(m, fig, "DSMC", o) for o in OUTS}
    assert all(g >= 0.0 for g in gain.values()) and max(gain.values()) >= 0.10
    assert gain["CA50"] >= 0.3 and gain["IMEP"] >= 0.6                 # measured: 35/71 % (fig2), 76/92 % (fig4a)
    assert claims[(fig[3:], "mean |CA50 error| [CAD], all with preview")]["holds"]


def test_overshoot_pssc_plus(paper_run):
    """fig2: no larger than the DSMC's (measured 5.8 % vs 10 %: the first cycle of the step to the
    unreachable 9 CAD). fig4a (CA50 held at 7 CAD while IMEP steps): the DSMC's coupling transients start
    from its steady offsets, the PSSC+'s from the target, so each counts in full. The steady-state map
    (steady_map.py) removes the load-dependent model error: 29.6 % without it, 10.0 % with the map on the
    input of the cycle alone, 5.86 % with its lag weights, 5.49 % with move_weight_SOI 0.03 (DSMC 7.13 %)."""
    out, m, claims = paper_run
    for o in OUTS:
        assert m["fig2"]["PSSC+"]["outputs"][o]["max_overshoot_pct"] <= m["fig2"]["DSMC"]["outputs"][o]["max_overshoot_pct"]
    assert m["fig2"]["PSSC+"]["outputs"]["CA50"]["max_overshoot_pct"] < 6.5              # measured 5.78
    for o in OUTS:
        assert m["fig4a"]["PSSC+"]["outputs"][o]["max_overshoot_pct"] <= m["fig4a"]["DSMC"]["outputs"][o]["max_overshoot_pct"]
    plus = m["fig4a"]["PSSC+"]["outputs"]["CA50"]["max_overshoot_pct"]
    dsmc = m["fig4a"]["DSMC"]["outputs"]["CA50"]["max_overshoot_pct"]
    assert plus < 6.2 and 6.5 < dsmc < 7.5                              # measured 5.49 and 7.13 %
    p = _col(out / "fig4a" / "PSSCplus.csv", "CA50", 62, 66)                # after the 680 -> 560 kPa step at 61
    assert np.max(p) - 7.0 < 0.1                                          # 0.41 CAD without the map
    assert claims[("4a", "max overshoot CA50 / IMEP [%]")]["holds"]


@pytest.mark.parametrize("fig, reachable", [("fig2", 3), ("fig4a", 5), ("fig4b", 4)])
def test_pssc_plus_steady_state_in_reachable_segments(paper_run, fig, reachable):
    _, m, _ = paper_run
    segs = paper.reachable_segments(m[fig]["PSSC+"])
    ok = [s for s in segs if s["reachable"]]
    assert len(ok) == reachable                         # fig2's 9 CAD / 690 kPa and fig4b's 12 CAD are not
    assert max(abs(s["CA50"]) for s in ok) < 0.05 and max(abs(s["IMEP"]) for s in ok) < 1.0
    d = paper.reachable_segments(m[fig]["DSMC"])
    assert max(abs(s["CA50"]) for s in d) > 0.1        # the paper's laws keep an offset (no offset-free filter)


@pytest.mark.parametrize("fig", ["fig2", "fig4a", "fig4b"])
def test_pssc_plus_moves_its_inputs_before_a_reachable_step(paper_run, fig):
    """Measured: the paper's PSSC and the DSMC first move their inputs in the step's own cycle (nothing in
    Eq. 20 or Eq. 7 pays for moving earlier); the PSSC+'s move cost starts it 2-3 cycles before (the step
    enters its preview N - 1 = 4 cycles ahead; moves above 1e-3 from 3 cycles on fig2/fig4b, 2 on fig4a with
    move_weight_SOI 0.03; 4 and 3 with 0.05)."""
    _, m, claims = paper_run
    seg = paper.reachable_segments(m[fig]["PSSC"])[1]
    step = seg["cycle"]
    for c in ("PSSC", "DSMC"):
        assert paper.first_input_move(m[fig][c]["csv"], step) == step
    first = paper.first_input_move(m[fig]["PSSC+"]["csv"], step)
    assert step - 4 <= first <= step - 2                                # the step enters the preview N - 1 = 4 ahead
    share = paper.share_before_step(m[fig]["PSSC+"]["csv"], step, first, seg["end_cycle"])
    assert 0.001 < share < 0.05                                         # measured 0.3 % (fig4a) .. 0.4 %
    row = claims[(fig[3:], f"first input move before the step at cycle {step} (cycle)")]
    assert (row["PSSC"], row["DSMC"], row["PSSCplus"], row["holds"]) == (step, step, first, True)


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
    assert p["outputs"]["CA50"]["max_overshoot_pct"] < d["outputs"]["CA50"]["max_overshoot_pct"]
    assert all(c["holds"] for k, c in claims.items() if k[0] == "3" and "overshoot" not in k[1])
    assert all(c["PSSCplus"] is not None for k, c in claims.items() if k[0] == "3")


def test_fig3_overshoot_claim_is_partly_with_its_cause(paper_run):
    """The paper: the PSSC is overshoot-free for both outputs, the DSMC overshoots. Ours: IMEP holds; CA50 only
    partly: the DSMC overshoots, but so does the PSSC, 10.8 % at the step of cycle 76 (9 -> 6 CAD), and the same
    PSSC without preview 0.1 %: preview carries the loop's steady offset at 9 CAD (the plant reaches 8.21 there,
    its published CA50_adm) beyond 6 CAD (tests/test_preview_overshoot.py measures the mechanism)."""
    out, m, claims = paper_run
    imep, ca50 = claims[("3", "max overshoot of IMEP [% of step]")], claims[("3", "max overshoot of CA50 [% of step]")]
    assert imep["verdict"] == "yes" and imep["PSSC"] < paper.NO_OVERSHOOT_PCT <= imep["DSMC"]
    assert ca50["verdict"] == "partly" and not ca50["holds"]
    assert ca50["PSSC"] == pytest.approx(10.76, abs=0.05) and ca50["DSMC"] > ca50["PSSC"] and ca50["PSSCplus"] < 3.0
    assert "< 1 % of the step" in ca50["paper"]
    unpreviewed = m["fig3"]["_" + paper.UNPREVIEWED]["outputs"]["CA50"]
    assert unpreviewed["max_overshoot_pct"] < paper.NO_OVERSHOOT_PCT                  # measured 0.11 %
    assert (out / "fig3" / f"{paper.UNPREVIEWED}.csv").is_file()
    for text in ("at the step of cycle 76 (9 -> 6 CAD)", "without preview 0.1 %", "so preview adds it",
                 "CA50_adm 8.21 CAD"):
        assert text in ca50["note"], (text, ca50["note"])
    seg = next(s for s in m["fig3"]["PSSC"]["outputs"]["CA50"]["segments"] if s["cycle"] == 51)
    assert seg["adm_end"] == pytest.approx(8.21, abs=0.01)       # published: what the plant reaches, not 9
    assert (out / "summary.md").read_text().count("| **partly** |") >= 2


def test_fig4a_constant_ca50(paper_run):
    _, m, _ = paper_run
    assert mae(m, "fig4a", "PSSC", "CA50") < 0.5         # paper: PSSC 0.5, DSMC 2 CAD; ours 0.18 both
    assert mae(m, "fig4a", "PSSC+", "CA50") < 0.1        # measured 0.043
    assert mae(m, "fig4a", "PSSC", "IMEP") < 10.0


def test_fig4b_pssc_holds_600_kpa(paper_run):
    out, m, claims = paper_run
    p = _col(out / "fig4b" / "PSSC.csv", "IMEP", 41, 60)
    d = _col(out / "fig4b" / "DSMC.csv", "IMEP", 41, 60)
    assert np.max(np.abs(p - 600.0)) < 10.0                              # the PSSC holds 600 kPa
    # the paper's DSMC loses IMEP here; ours does not (IMEP hardly depends on SOI in our plant)
    assert np.mean(np.abs(p - 600.0)) <= np.mean(np.abs(d - 600.0)) + 0.5
    assert m["fig4b"]["DSMC"]["saturated_cycles"]["SOI"] > 0             # 12 CAD drives SOI to its bound
    note = claims[("4b", "mean |IMEP - 600| over cycles 41-60 [kPa]")]["note"]
    soi = _col(out / "fig4b" / "DSMC.csv", "SOI", 40, 60)
    assert f"the DSMC moves SOI by {np.ptp(soi):.1f} CAD over cycles 40-60" in note, note   # the run's numbers


@pytest.mark.parametrize("fig", ["fig5a", "fig5b"])
def test_fig5_against_the_ideal_open_loop(paper_run, fig):
    out, m, claims = paper_run
    ideal = m[fig]["_ideal"]
    for o in OUTS:
        assert mae(m, fig, "PSSC+", o) <= 1.1 * ideal[o]["mae"]
        assert mae(m, fig, "PSSC", o) <= 1.1 * ideal[o]["mae"]        # noise-aware filter: both ~1.0
    assert 1.8 < ideal["CA50"]["mae"] < 2.4 and 20.0 < ideal["IMEP"]["mae"] < 25.0   # cv 2 CAD / 25 kPa
    # the open loop held the noise-free PSSC+ run's segment-end inputs, one per segment
    assert len(ideal["inputs"]) == len(paper.reachable_segments(m[fig]["PSSC+"]))
    assert claims[(fig[3:], "mean |error| / ideal open loop's, CA50 / IMEP")]["holds"]


def _col(csv, column, first, last):
    data = read_csv(str(csv))
    sel = (data["cycle"] >= first) & (data["cycle"] <= last)
    return np.asarray(data[column], float)[sel]


def test_variability_notes_name_the_runs_own_variability_and_the_ideal_open_loop(tmp_path):
    (tmp_path / "PSSC.json").write_text(json.dumps({"parameters": {"plant": {
        "cv_CA50": 3.0, "noise_CA50": 0.25, "cv_IMEP": 10.0, "noise_IMEP": 2.0}}}))
    run = {"csv": str(tmp_path / "PSSC.csv")}
    notes = paper.variability_notes(run, {"CA50": {"mae": 2.345}, "IMEP": {"mae": 11.0}})
    assert notes["CA50"].startswith("our CA50 varies by 3 CAD from cycle to cycle at constant inputs plus 0.25 CAD "
                                    "sensor noise: the ideal open loop's mean |error| is 2.35 CAD;"), notes
    assert "by 10 kPa" in notes["IMEP"] and "plus 2 kPa" in notes["IMEP"] and "11 kPa" in notes["IMEP"]
    assert "ideal open loop" not in paper.variability_notes(run)["CA50"]
    (tmp_path / "PSSC.json").write_text(json.dumps({"parameters": {"plant": {}}}))
    assert paper.variability_notes(run) == {"CA50": "", "IMEP": ""}
