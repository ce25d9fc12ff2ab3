"""Kalman filter: error convergence with process/measurement noise; offset-free mode."""
import numpy as np
import pytest

from fmu_controller.controller import ControllerSettings, CycleController, Status
from fmu_controller.kalman import KalmanFilter
from fmu_controller.linear_model import synthetic_rcci_model

Q_STD = np.array([0.5, 5.0, 20.0, 5.0])
R_STD = np.array([1.0, 10.0])


@pytest.fixture(scope="module")
def model():
    return synthetic_rcci_model()


@pytest.mark.parametrize("mode", ["steady", "time_varying"])
def test_estimation_error_converges_with_noise(model, mode):
    rng = np.random.default_rng(11)
    kf = KalmanFilter(model.A, model.B, model.C, Q=Q_STD ** 2, R=R_STD ** 2, mode=mode)
    x = np.array([3.0, 80.0, 300.0, 40.0])     # true initial state, estimate starts at 0
    errs = []
    for k in range(5000):
        y = model.C @ x + rng.normal(size=2) * R_STD
        kf.correct(y)
        errs.append(kf.x - x)
        u = np.array([5.0 * np.sin(0.05 * k), 2.0 * np.cos(0.031 * k)])
        kf.predict(u)
        x = model.A @ x + model.B @ u + rng.normal(size=4) * Q_STD
    errs = np.array(errs)
    sd = np.sqrt(np.diag(kf.P_post_steady))
    # initial error decays to the noise level within a few cycles
    assert np.abs(errs[0][2]) > 3 * sd[2]          # P_soc starts far off (unmeasured)
    assert np.all(np.abs(errs[10:20]).mean(axis=0) < 3 * sd)
    # long-run error: unbiased and with the covariance the filter predicts (within 15 %)
    e = errs[100:]
    assert np.all(np.abs(e.mean(axis=0)) < 0.1 * sd)
    ratio = e.std(axis=0) / sd
    print(f"\n{mode}: empirical / predicted posterior std = {np.round(ratio, 3)}")
    assert np.all((ratio > 0.85) & (ratio < 1.15))
    if mode == "time_varying":
        np.testing.assert_allclose(kf.P, kf.P_steady, rtol=1e-6)


def test_offset_free_removes_steady_state_error(model):
    """Plant with 15 % lower fuel gain and an output offset; the nominal design model is used."""
    B_plant = model.B.copy()
    B_plant[:, 1] *= 0.85
    offset = np.array([0.8, -12.0])
    yd = (8.0, 600.0)
    res = {}
    for of in (False, True):
        for law in ("pssc", "dsmc"):
            ctrl = CycleController(model, ControllerSettings(offset_free=of, law=law))
            x = np.zeros(4)
            for _ in range(400):
                y = model.C @ x + model.y0 + offset
                o = ctrl.step(y[0], y[1], *yd)
                x = model.A @ x + B_plant @ (np.array([o.SOI, o.FQ]) - model.u0)
            assert not (o.status & (Status.INTERNAL_ERROR | Status.ESTIMATE_RESET))
            res[(of, law)] = model.C @ x + model.y0 + offset - yd
    print("\nsteady-state error (CA50, IMEP):", {k: np.round(v, 4) for k, v in res.items()})
    for law in ("pssc", "dsmc"):
        np.testing.assert_allclose(res[(True, law)], 0.0, atol=1e-6)
        assert np.max(np.abs(res[(False, law)]) / [1.0, 10.0]) > 0.1


def test_bad_covariances(model):
    with pytest.raises(ValueError, match="R must be positive definite"):
        KalmanFilter(model.A, model.B, model.C, Q=Q_STD ** 2, R=[1.0, 0.0])
    with pytest.raises(ValueError, match="Q must be 4x4"):
        KalmanFilter(model.A, model.B, model.C, Q=[1.0, 1.0], R=R_STD ** 2)
    with pytest.raises(ValueError, match="eigenvalue at 1"):
        A = model.A.copy()
        A[1, :] = [0, 1, 0, 0]
        KalmanFilter(A, model.B, model.C, Q=Q_STD ** 2, R=R_STD ** 2, offset_free=True)
