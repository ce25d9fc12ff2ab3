"""Black-box identification (cosim.tools.identification.identify_arx): orders, realisation with CB = B_1, and a
controller that runs on the non-physical states and says it has no T_soc/P_soc estimate."""
from __future__ import annotations

import math

import numpy as np

from cosim.tools import linearize as lin
from fmu_controller.controller import ControllerSettings, CycleController
from fmu_controller.linear_model import LinearModel

from tests.arx_plant import A1, A2, B1, B2, U0, Y0, identify, simulate


def test_recovers_a_known_arx_model_with_cb_equal_b1():
    model = identify()
    assert model["identification"]["orders"] == {"na": 2, "nb": 2}
    A, B, C = (np.array(model[k]) for k in ("A", "B", "C"))
    np.testing.assert_allclose(C @ B, B1, atol=1e-9)
    np.testing.assert_allclose(A[:2, :2], A1, atol=1e-9)
    np.testing.assert_allclose(A[:2, 2:4], A2, atol=1e-9)
    np.testing.assert_allclose(A[:2, 4:6], B2, atol=1e-9)
    assert model["analysis"]["rank_CB"] == 2
    assert max(model["fit"]["free_run_rmse"].values()) < 1e-8
    assert model["states"] == ["CA50", "IMEP", "CA50[k-1]", "IMEP[k-1]", "SOI[k-1]", "FQ[k-1]"]
    assert len(model["process_std"]) == 6


def test_noisy_data_still_gives_a_usable_model_and_reports_its_error():
    model = identify(noise=0.3)
    assert model["analysis"]["rank_CB"] == 2 and model["analysis"]["spectral_radius"] < 1
    np.testing.assert_allclose(np.array(model["C"]) @ np.array(model["B"]), B1, rtol=0.05, atol=0.05)
    assert 0.2 < model["fit"]["one_step_rmse"]["CA50"] < 0.45  # the noise level, on held-out data


def test_controller_runs_on_the_black_box_model_without_physical_estimates():
    model = identify()
    lm = LinearModel.from_dict(model)
    s = ControllerSettings(SOI_min=13, SOI_max=37, FQ_min=26, FQ_max=34, IMEP_min=160, IMEP_max=1600,
                           CA50_min=-8, CA50_max=32)
    for law in ("pssc", "dsmc"):
        c = CycleController(lm, s, law=law)
        first = c.initial_output()
        assert math.isnan(first.T_soc_est) and math.isnan(first.P_soc_est)
        out = c.step(12.0, 800.0, 10.0, 850.0)
        assert out.status == 0 and math.isnan(out.T_soc_est) and math.isnan(out.P_soc_est)
        assert 13 <= out.SOI <= 37 and 26 <= out.FQ <= 34


def _arx_plant(A1_, B1_, B2_, u):
    """y(k) = A1 y(k-1) + B1 u(k) + B2 u(k-1) in deviations (row k of u produces y[k])."""
    du, dy = u - U0, np.zeros((len(u), 2))
    for k in range(len(u)):
        dy[k] = (A1_ @ dy[k - 1] + B2_ @ du[k - 1] if k else 0) + B1_ @ du[k]
    return Y0 + dy


def test_an_open_loop_unstable_minimum_phase_plant_is_identified():
    """The sliding design needs minimum phase, not open-loop stability: a drifting CA50 is a usable model."""
    u = lin.excitation(300, U0, np.array([6.0, 2.0]), seed=3)
    model = lin.identify_arx(Y0, _arx_plant(np.diag([1.05, 0.2]), B1, 0 * B2, u), U0, u, 1 / 3, {})
    a = model["analysis"]
    assert a["spectral_radius"] > 1.0 and a["minimum_phase"] and a["rank_CB"] == 2
    for law in ("pssc", "dsmc"):
        CycleController(LinearModel.from_dict(model), ControllerSettings(IMEP_max=5000, CA50_max=90, CA50_min=-60,
                                                                        IMEP_min=-500), law=law)


def test_a_non_minimum_phase_order_is_screened_out_and_the_zeros_reported():
    """A plant with a zero at -1.5 (B2 = 1.5 B1): the exact ARX(1, 2) fit is not minimum phase, so it is not
    chosen; every candidate records whether it is, and the summary shows the chosen model's zeros."""
    u = lin.excitation(1500, U0, np.array([6.0, 2.0]), seed=3)
    model = lin.identify_arx(Y0, _arx_plant(0.3 * np.eye(2), B1, 1.5 * B1, u), U0, u, 1 / 3, {})
    by_order = {(c["na"], c["nb"]): c for c in model["identification"]["order_selection"]}
    assert by_order[(1, 2)]["minimum_phase"] is False and by_order[(1, 1)]["minimum_phase"] is True
    assert model["analysis"]["minimum_phase"] is True
    assert model["identification"]["orders"] != {"na": 1, "nb": 2}
    assert "(minimum phase, as the sliding design needs)" in lin.summary(model)


def test_the_transmission_zeros_are_those_the_sliding_law_leaves():
    from fmu_controller.linear_model import transmission_zeros
    from fmu_controller.sliding import SlidingDesign

    model = identify()
    A, B, C = (np.array(model[k]) for k in ("A", "B", "C"))
    zeros = transmission_zeros(A, B, C)
    cl = np.linalg.eigvals(SlidingDesign(A, B, C, np.diag([-0.5, -0.3])).A_cl)
    expected = sorted(cl, key=lambda z: (round(z.real, 9), round(z.imag, 9)))
    found = sorted([*zeros, 0.5, 0.3], key=lambda z: (round(z.real, 9), round(z.imag, 9)))
    np.testing.assert_allclose(np.array(found, complex), np.array(expected, complex), atol=1e-9)
    assert [[round(re, 12), round(im, 12)] for re, im in model["analysis"]["transmission_zeros"]] == \
        [[round(z.real, 12), round(z.imag, 12)] for z in zeros]
