"""Fig. 3 with preview: where the paper PSSC's CA50 overshoot comes from, measured on the plant (the engine's
Python model and the controller, Gauss-Seidel as our master, no FMI), and what it is not.

Cause: with preview the law is Eq. 7 as printed, H(k) = y_d(k) (the PSSC's optimum where nothing binds), so
on the model e(k+1) = -beta e(k) holds across a target step: the error against the OLD target is halved
and laid onto the new one. The paper's laws have no offset-free filter, so the loop sits with a steady
offset at each target; at a step in the direction of that offset it is carried beyond the new target.
Fig. 3's step of cycle 76 (9 -> 6 CAD): the estimate's CA50 sits 0.35 CAD below 9 (the plant 1.01 below),
the law aims at 6 - 0.175 and the plant, below the model, gives 5.68 (10.8 % of the step). Without
preview (H(k) = y_d(k + 1)) the error is taken against the new target: 0.1 %.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cosim.loop.metrics import MetricsStream
from cosim.loop.scenario import load_scenario
from fmu_controller.controller import ControllerSettings, CycleController
from fmu_controller.linear_model import LinearModel
from fmu_plant.engine import OperatingConditions, RCCIEngineModel

MODEL = Path(__file__).resolve().parents[1] / "models" / "rcci_linear.json"
BETA = -0.5                                   # the default beta_CA50: e(k+1) = 0.5 e(k)
COLUMNS = ["CA50_ref", "CA50", "CA50_adm", "IMEP_ref", "IMEP", "SOI", "FQ"]


def closed_loop(preview, cycles=80, targets=None, watch=(), **settings):
    """Fig. 3 (FQ_min = 19) on the plant; returns the CA50 metrics, the columns and, for each cycle k in ``watch``,
    the estimate's CA50 C x(k|k), the model's prediction of CA50(k+1) for the command returned, the output
    and x(k|k) (deviation)."""
    sc = load_scenario("fig3")
    t = sc.target_table(cycles + 10)
    r_ca, r_im = t["CA50"], t["IMEP"]
    if targets is not None:
        r_ca = targets(np.arange(1, len(r_ca) + 1), np.asarray(r_ca)).tolist()
    model = LinearModel.from_json(MODEL)
    ctrl = CycleController(model, ControllerSettings(FQ_min=float(sc.controller["FQ_min"]), preview=preview,
                                                     **settings))
    plant = RCCIEngineModel(OperatingConditions(**sc.operating))
    out = ctrl.initial_output()
    plant.reset(out.SOI, out.FQ)
    rows, seen = [], {}
    for k in range(1, cycles + 1):
        y = plant.step(out.SOI, out.FQ)
        rows.append((r_ca[k - 1], y.CA50, out.CA50_adm, r_im[k - 1], y.IMEP, out.SOI, out.FQ))
        out = ctrl.step(y.CA50, y.IMEP, r_ca[k], r_im[k], r_ca[k + 1:k + 1 + preview], r_im[k + 1:k + 1 + preview])
        if k in watch:
            x = ctrl.kf.x_post[:model.n]
            u = np.array([out.SOI, out.FQ]) - model.u0
            seen[k] = (float(model.C[0] @ x + model.y0[0]),
                       float(model.C[0] @ (model.A @ x + model.B @ u) + model.y0[0]), out, x.copy())
    stream = MetricsStream(COLUMNS)
    stream.add_rows(np.array(rows, float))
    return stream.result("fig3", {})["outputs"]["CA50"], dict(zip(COLUMNS, np.array(rows, float).T)), seen


def step_at(metrics, cycle):
    return next(s for s in metrics["steps"] if s["cycle"] == cycle)


def test_preview_carries_the_offset_at_the_old_target_beyond_the_new_one():
    m5, a5, seen5 = closed_loop(5, watch=(75,))
    m0, _, seen0 = closed_loop(0, watch=(75,))
    assert step_at(m5, 76)["overshoot_pct"] == pytest.approx(10.76, abs=0.05)      # CA50 5.68 < 6
    assert a5["CA50"][75] == pytest.approx(5.677, abs=0.002)
    assert step_at(m0, 76)["overshoot_pct"] < 0.2                                    # measured 0.11 %
    est, pred5, _, _ = seen5[75]
    assert est - 9.0 == pytest.approx(-0.350, abs=0.002)        # the loop's steady offset at 9 CAD (model terms)
    assert a5["CA50"][74] - 9.0 == pytest.approx(-1.011, abs=0.002)                 # ... and on the plant
    assert pred5 == pytest.approx(6.0 - BETA * (est - 9.0), abs=1e-3)               # Eq. 7, H(k) = y_d(k) = 9
    est0, pred0, _, _ = seen0[75]
    assert pred0 == pytest.approx(6.0 - BETA * (est0 - 6.0), abs=1e-3)              # H(k) = y_d(k+1) = 6
    assert pred5 < 6.0 < pred0                                   # the model already plans the overshoot
    assert a5["CA50"][75] < pred5                                # and the plant falls 0.15 CAD below the model


def test_an_offset_free_filter_removes_it():
    """The PSSC with preview and the output-disturbance estimate (not the paper's: the PSSC+ has it) settles
    on its admissible reference, so there is no offset to carry."""
    m, _, _ = closed_loop(5, offset_free=True)
    assert m["max_overshoot_pct"] < 1.0


def test_not_the_unreachable_target_nor_the_fq_bound_nor_the_projection():
    """The other candidates, measured at the step of cycle 76:
    * an old target the plant reaches (7.5 CAD at 690 kPa instead of 9) overshoots too (16 % of its 1.5 CAD
      step): the model's offset suffices, the unreachable 9 CAD only makes the plant's offset larger;
    * the previewed targets' projection keeps CA50 (580 kPa goes to the lowest admissible IMEP, 6 CAD stays);
    * FQ_min binds (Eq. 7 towards the projected targets wants FQ 18.99 < 19, the PSSC holds 19 inside its
      terminal set), but the PSSC's planned CA50 is Eq. 7's to 1e-3 CAD: the bound does not move CA50."""
    m, _, _ = closed_loop(5, targets=lambda k, ca: np.where((k >= 51) & (k < 76), 7.5, ca))
    assert step_at(m, 76)["overshoot_pct"] > 10.0                                     # measured 16.1 %
    _, a, seen = closed_loop(5, watch=(75,))
    est, pred, out, x = seen[75]
    assert out.CA50_adm == 6.0 and 595.0 < out.IMEP_adm < 605.0                     # projected: CA50 kept
    model = LinearModel.from_json(MODEL)
    design = CycleController(model, ControllerSettings(law="dsmc")).design
    u_eq = design.u_eq(x, np.array([9.0, 690.0]) - model.y0, np.array([6.0, out.IMEP_adm]) - model.y0)
    assert u_eq[1] + model.u0[1] < 19.0 - 1e-3 and out.FQ == pytest.approx(19.0, abs=1e-9)   # the bound binds
    pred_eq = float(model.C[0] @ (model.A @ x + model.B @ u_eq) + model.y0[0])
    assert pred == pytest.approx(pred_eq, abs=1e-3)
