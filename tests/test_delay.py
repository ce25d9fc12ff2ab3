"""delay_cycles: the controllers predict through the extra loop delay of Jacobi masters.

Loops mirror cosim.loop.master: in step k the plant runs cycle k with the controller's last command; the
controller is given the target of the cycle its command is for (k + 1) and the measurement y(k)
(Gauss-Seidel, loop delay 1) or y(k - 1) (Jacobi, loop delay 2; y(0) = the plant's initial output).
Targets: fig4a (CA50 held at 7 CAD while the IMEP target steps), 100 cycles.
"""
from __future__ import annotations

from collections import deque

import numpy as np
import pytest

from fmu_controller.controller import MAX_DELAY_CYCLES, ControllerSettings, CycleController
from fmu_controller.linear_model import LinearModel
from fmu_controller.fmu_adapter import MODEL_IN_RESOURCES


from pathlib import Path

MODEL_JSON = Path(__file__).resolve().parents[1] / MODEL_IN_RESOURCES
IMEP_STEPS = ((1, 600.0), (21, 540.0), (41, 680.0), (61, 560.0), (81, 640.0))  # fig4a
CYCLES = 100
W_STD = np.array([0.3, 3.0, 10.0, 3.0])   # process noise per cycle on (CA50, T_soc, P_soc, IMEP)
V_STD = np.array([0.3, 5.0])              # measurement noise on (CA50, IMEP)


def target(k: int):
    """fig4a targets of cycle k (1-based; earlier cycles: the first target)."""
    return 7.0, [imep for start, imep in IMEP_STEPS if max(k, 1) >= start][-1]


@pytest.fixture(scope="module")
def model():
    return LinearModel.from_json(MODEL_JSON)


def linear_loop(model, loop_delay, delay_cycles, noise=0.0, seed=0, law="pssc"):
    """Closed loop on the linear design model; returns (y per cycle, |y - target| per cycle)."""
    ctrl = CycleController(model, ControllerSettings(delay_cycles=delay_cycles, law=law))
    o = ctrl.initial_output()
    u = np.array([o.SOI, o.FQ])
    rng = np.random.default_rng(seed)
    x = np.zeros(model.n)
    unseen = deque([model.y0.copy()] * (loop_delay - 1))  # measurements the controller has not read yet
    ys, errors = [], []
    for k in range(1, CYCLES + 1):
        x = model.A @ x + model.B @ (u - model.u0) + noise * W_STD * rng.standard_normal(model.n)
        y = model.C @ x + model.y0
        ys.append(y)
        errors.append(np.abs(y - target(k)))
        unseen.append(y + noise * V_STD * rng.standard_normal(2))
        y_read = unseen.popleft()
        o = ctrl.step(y_read[0], y_read[1], *target(k + 1))
        u = np.array([o.SOI, o.FQ])
    return np.array(ys), np.array(errors)


def test_delay_cycles_is_validated():
    for bad in (0, -1, MAX_DELAY_CYCLES + 1, 1.5, True, "2", None):
        with pytest.raises(ValueError, match="delay_cycles"):
            ControllerSettings(delay_cycles=bad).validate()
    ControllerSettings(delay_cycles=MAX_DELAY_CYCLES).validate()


@pytest.mark.parametrize("law", ["pssc", "dsmc"])
def test_noise_free_jacobi_with_delay_cycles_2_equals_gauss_seidel(model, law):
    """On the design model the prediction is exact: 2 cycles of delay + delay_cycles 2 gives the
    trajectory of 1 cycle of delay + delay_cycles 1; delay_cycles 1 under 2 cycles of delay does not."""
    y11, e11 = linear_loop(model, 1, 1, law=law)
    y22, e22 = linear_loop(model, 2, 2, law=law)
    y21, e21 = linear_loop(model, 2, 1, law=law)
    m11, m22, m21 = e11.mean(0), e22.mean(0), e21.mean(0)
    print(f"\n[{law}] linear model, no noise, mean |error| (CA50 CAD, IMEP kPa): "
          f"delay 1/d=1 {m11.round(4)}, delay 2/d=2 {m22.round(4)}, delay 2/d=1 {m21.round(4)}; "
          f"max |y(2,2) - y(1,1)| = {np.abs(y22 - y11).max():.2e}")
    np.testing.assert_allclose(y22, y11, rtol=0, atol=1e-9)
    assert m21[0] > 2.0 * m22[0]          # the coupled output (CA50 while IMEP steps) suffers most
    assert m21[1] > m22[1]
    assert np.abs(y21 - y11).max() > 0.1  # overshoot of the unpredicted delay (IMEP, kPa)


def test_with_noise_delay_cycles_2_tracks_as_well_as_delay_1(model):
    """Process and measurement noise, 4 seeds: delay 2 + delay_cycles 2 within 5 % of delay 1, and
    better than delay 2 + delay_cycles 1 in CA50 (noise dominates the error, so the margin is small)."""
    runs = {cfg: np.mean([linear_loop(model, *cfg, noise=1.0, seed=s)[1].mean(0) for s in range(4)], axis=0)
            for cfg in ((1, 1), (2, 2), (2, 1))}
    print("\nlinear model, noise, mean |error| (CA50 CAD, IMEP kPa): "
          + ", ".join(f"delay {a}/d={b} {v.round(4)}" for (a, b), v in runs.items()))
    np.testing.assert_allclose(runs[(2, 2)], runs[(1, 1)], rtol=0.05)
    assert runs[(2, 1)][0] > 1.03 * runs[(2, 2)][0]


# -- through the master: Jacobi (2 cycles of loop delay) vs Gauss-Seidel (1) on fig4a ----------------
def master_errors(plant_fmu, pssc_fmu, order, delay_cycles, out):
    """Mean |CA50 error| [CAD], |IMEP error| [kPa] of cosim.loop.master.run on fig4a."""
    from fmpy.util import read_csv

    from cosim.loop.master import run
    from cosim.loop.scenario import load_scenario

    result = run(plant_fmu, pssc_fmu, load_scenario("fig4a"), out, order=order,
                 overrides={"controller": {"delay_cycles": delay_cycles}}, progress=False)
    assert result.ok, result.error
    data = read_csv(str(result.csv))
    return np.array([np.mean(np.abs(data[y] - data[f"{y}_ref"])) for y in ("CA50", "IMEP")])


def test_jacobi_with_delay_cycles_2_tracks_like_gauss_seidel_on_fig4a(built, tmp_path):
    plant_fmu, pssc_fmu = built("RCCIEngine"), built("PSSC")
    gs = master_errors(plant_fmu, pssc_fmu, "gauss-seidel", 1, tmp_path / "gs")
    j2 = master_errors(plant_fmu, pssc_fmu, "jacobi", 2, tmp_path / "j2")
    j1 = master_errors(plant_fmu, pssc_fmu, "jacobi", 1, tmp_path / "j1")
    print(f"\nfig4a through the master, mean |error| (CA50 CAD, IMEP kPa): gauss-seidel/d=1 {gs.round(4)}, "
          f"jacobi/d=2 {j2.round(4)}, jacobi/d=1 {j1.round(4)}; ratio jacobi/d=2 : gauss-seidel {(j2 / gs).round(3)}")
    np.testing.assert_allclose(j2, gs, rtol=0.10)  # within 10 % of the Gauss-Seidel loop
    assert j1[0] > 1.1 * j2[0]  # without the prediction, Jacobi's extra cycle of delay costs CA50 accuracy


def test_jacobi_master_sets_delay_cycles_2_by_default(built, tmp_path):
    """Unless the scenario or --set gives delay_cycles, the Jacobi master sets 2 (its loop delay) and
    Gauss-Seidel 1: recorded in the metadata, and the Jacobi run is the one with delay_cycles = 2 set."""
    import json

    from fmpy.util import read_csv

    from cosim.loop.master import run
    from cosim.loop.scenario import load_scenario

    plant_fmu, pssc_fmu = built("RCCIEngine"), built("PSSC")
    sc = load_scenario("fig4a")
    runs = {}
    for key, order, over in (("jacobi", "jacobi", {}), ("jacobi-2", "jacobi", {"delay_cycles": 2}),
                             ("gauss-seidel", "gauss-seidel", {})):
        r = run(plant_fmu, pssc_fmu, sc, tmp_path / key, order=order, cycles=30,
                overrides={"controller": over}, progress=False)
        assert r.ok, r.error
        runs[key] = (json.loads(r.meta.read_text())["parameters"]["controller"], read_csv(str(r.csv)))
    assert runs["jacobi"][0]["delay_cycles"] == 2 and runs["gauss-seidel"][0]["delay_cycles"] == 1
    for name in ("CA50", "IMEP", "SOI", "FQ"):
        assert np.array_equal(runs["jacobi"][1][name], runs["jacobi-2"][1][name]), name
    assert np.max(np.abs(runs["jacobi"][1]["SOI"] - runs["gauss-seidel"][1]["SOI"])) > 0.01
