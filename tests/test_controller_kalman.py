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
    with pytest.raises(ValueError, match="^offset-free filter: A has an eigenvalue at 1, the output "
                                         "disturbance is not detectable$"):
        A = model.A.copy()
        A[1, :] = [0, 1, 0, 0]
        KalmanFilter(A, model.B, model.C, Q=Q_STD ** 2, R=R_STD ** 2, offset_free=True)


# -- construction, covariances and state (fast unit checks; they also kill kalman.py's mutants) -------
def test_covariances_are_symmetrised_and_checked(model):
    """A non-symmetric Q or R is replaced by its symmetric part (a + a')/2; Q must be PSD, R, Qd PD."""
    Q = np.diag(Q_STD ** 2)
    Q[0, 1] = 0.2                                   # symmetric part: 0.1 at (0, 1) and (1, 0)
    kf = KalmanFilter(model.A, model.B, model.C, Q=Q, R=R_STD ** 2)
    assert kf.Q[0, 1] == kf.Q[1, 0] == 0.1 and kf.Q[0, 0] == Q[0, 0]
    np.testing.assert_array_equal(kf.R, np.diag(R_STD ** 2))
    with pytest.raises(ValueError, match="Q must be positive semidefinite"):
        KalmanFilter(model.A, model.B, model.C, Q=[1.0, 1.0, -1e-9, 1.0], R=R_STD ** 2)
    KalmanFilter(model.A, model.B, model.C, Q=[1.0, 1.0, -1e-12, 1.0], R=R_STD ** 2)   # rounding: accepted
    KalmanFilter(model.A, model.B, model.C, Q=np.zeros(4), R=[1e-12, 1e-12])           # Q = 0 is PSD
    with pytest.raises(ValueError, match=r"R must be positive definite, got \[\[1.0, 0.0\], \[0.0, -1.0\]\]"):
        KalmanFilter(model.A, model.B, model.C, Q=Q_STD ** 2, R=[1.0, -1.0])
    with pytest.raises(ValueError, match=r"Qd must be positive definite, got \[\[1.0, 0.0\], \[0.0, 0.0\]\]"):
        KalmanFilter(model.A, model.B, model.C, Q=Q_STD ** 2, R=R_STD ** 2, offset_free=True, Qd=[1.0, 0.0])
    with pytest.raises(ValueError, match="R must be 2x2"):
        KalmanFilter(model.A, model.B, model.C, Q=Q_STD ** 2, R=[1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match="Qd must be 2x2"):
        KalmanFilter(model.A, model.B, model.C, Q=Q_STD ** 2, R=R_STD ** 2, offset_free=True, Qd=[1.0])
    with pytest.raises(ValueError, match="mode must be 'steady' or 'time_varying', got 'kalman'"):
        KalmanFilter(model.A, model.B, model.C, Q=Q_STD ** 2, R=R_STD ** 2, mode="kalman")


def test_steady_gain_is_the_dare_solution(model):
    """P_steady solves the filter DARE P = A (P - P C' S^-1 C P) A' + Q, M = P C' S^-1, and the
    posterior covariance is (I - M C) P; offset-free: the augmented pair [[A, 0], [0, I]], [C, I]."""
    for of in (False, True):
        kf = KalmanFilter(model.A, model.B, model.C, Q=Q_STD ** 2, R=R_STD ** 2, offset_free=of,
                          Qd=[0.04, 9.0])
        A, C, Q, R, P = kf.A, kf.C, kf.Q, kf.R, kf.P_steady
        na = 4 + 2 * of
        assert kf.na == na and A.shape == (na, na) and kf.B.shape == (na, 2) and C.shape == (2, na)
        S = C @ P @ C.T + R
        M = P @ C.T @ np.linalg.inv(S)
        np.testing.assert_allclose(A @ (P - M @ C @ P) @ A.T + Q, P, rtol=1e-9, atol=1e-9)
        np.testing.assert_array_equal(P, P.T)
        np.testing.assert_allclose(kf.M_steady, M, rtol=1e-12)
        np.testing.assert_allclose(kf.P_post_steady, (np.eye(na) - M @ C) @ P, rtol=1e-12, atol=1e-12)
        assert np.all(np.abs(np.linalg.eigvals(A - A @ M @ C)) < 1)          # stable error dynamics
        if of:
            np.testing.assert_array_equal(A[:4, :4], model.A)
            np.testing.assert_array_equal(A[4:, 4:], np.eye(2))
            np.testing.assert_array_equal(A[:4, 4:], 0.0)
            np.testing.assert_array_equal(A[4:, :4], 0.0)
            np.testing.assert_array_equal(kf.B, np.vstack([model.B, np.zeros((2, 2))]))
            np.testing.assert_array_equal(C, np.hstack([model.C, np.eye(2)]))
            np.testing.assert_array_equal(Q, np.block([[np.diag(Q_STD ** 2), np.zeros((4, 2))],
                                                       [np.zeros((2, 4)), np.diag([0.04, 9.0])]]))


def test_offset_free_default_Qd_is_1e_2(model):
    kf = KalmanFilter(model.A, model.B, model.C, Q=Q_STD ** 2, R=R_STD ** 2, offset_free=True)
    np.testing.assert_array_equal(kf.Q[4:, 4:], np.diag([1e-2, 1e-2]))
    A = model.A.copy()
    A[1, :] = [0, 0.999, 0, 0]                       # an eigenvalue 1e-3 from 1 is detectable
    KalmanFilter(A, model.B, model.C, Q=Q_STD ** 2, R=R_STD ** 2, offset_free=True)
    # the limit: eigenvalues 1 +- 1e-9 i, exactly 1e-9 from 1, still pass the offset-free check
    # (scipy >= 1.17's DARE may then refuse the pencil itself: that error, not the check's)
    A = np.array([[1.0, -1e-9], [1e-9, 1.0]])
    try:
        KalmanFilter(A, np.eye(2), np.eye(2), Q=[1.0, 1.0], R=[1.0, 1.0], offset_free=True)
    except ValueError as exc:
        assert str(exc).startswith("Kalman filter: the DARE has no stabilising solution"), exc
    with pytest.raises(ValueError, match="P0 must be 6x6"):
        KalmanFilter(model.A, model.B, model.C, Q=Q_STD ** 2, R=R_STD ** 2, offset_free=True,
                     mode="time_varying", P0=np.eye(4))


def test_undetectable_pair_is_a_value_error(model):
    """An unstable mode no output sees: no stabilising DARE solution, a ValueError saying why."""
    A = np.diag([1.5, 0.5])
    with pytest.raises(ValueError, match=r"^Kalman filter: the DARE has no stabilising solution \(.*\); "
                                         r"is \(A, C\) detectable\?$"):
        KalmanFilter(A, np.ones((2, 1)), [[0.0, 1.0]], Q=[1.0, 1.0], R=[1.0])


def test_one_cycle_by_hand(model):
    """correct: x+ = x- + M (y - C x-); predict: x- = A x+ + B u; time-varying P from P0 = 10 Q
    (default) or the given P0, Joseph-form update and P = A P A' + Q."""
    y, u, x0 = np.array([1.5, -30.0]), np.array([2.0, -0.5]), np.array([0.1, 2.0, -5.0, 1.0])
    for mode in ("steady", "time_varying"):
        for P0 in (None, np.diag([1.0, 4.0, 9.0, 16.0])):
            kf = KalmanFilter(model.A, model.B, model.C, Q=Q_STD ** 2, R=R_STD ** 2, mode=mode, P0=P0)
            P = kf.P_steady if mode == "steady" else (10.0 * np.diag(Q_STD ** 2) if P0 is None else P0)
            np.testing.assert_array_equal(kf.P, P)
            kf.reset(x0)
            np.testing.assert_array_equal(kf.x_prior, x0)
            np.testing.assert_array_equal(kf.x_post, x0)
            M = P @ model.C.T @ np.linalg.inv(model.C @ P @ model.C.T + kf.R)
            xp = x0 + M @ (y - model.C @ x0)
            np.testing.assert_allclose(kf.correct(y), xp, rtol=1e-12)
            np.testing.assert_allclose(kf.x, xp, rtol=1e-12)
            np.testing.assert_array_equal(kf.d, [0.0, 0.0])
            if mode == "time_varying":
                IMC = np.eye(4) - M @ model.C
                P = IMC @ P @ IMC.T + M @ kf.R @ M.T
                np.testing.assert_allclose(kf.P, P, rtol=1e-10)
            out = kf.predict(u)
            assert out is kf.x_prior
            np.testing.assert_allclose(out, model.A @ xp + model.B @ u, rtol=1e-12)
            if mode == "time_varying":
                np.testing.assert_allclose(kf.P, model.A @ P @ model.A.T + kf.Q, rtol=1e-10)
            else:
                np.testing.assert_array_equal(kf.P, kf.P_steady)
            # no measurement: the posterior is the prior (a copy)
            np.testing.assert_array_equal(kf.skip_correct(), kf.x_prior)
            assert kf.x_post is not kf.x_prior
            # reset: the operating point, P back to its start
            kf.reset()
            np.testing.assert_array_equal(kf.x_prior, 0.0)
            np.testing.assert_array_equal(kf.x_post, 0.0)
            np.testing.assert_array_equal(kf.P, kf.P_steady if mode == "steady" else
                                          (10.0 * np.diag(Q_STD ** 2) if P0 is None else P0))


def test_offset_free_reset_and_disturbance(model):
    kf = KalmanFilter(model.A, model.B, model.C, Q=Q_STD ** 2, R=R_STD ** 2, offset_free=True)
    kf.reset([1.0, 2.0, 3.0, 4.0])                  # the state part only: d starts at 0
    np.testing.assert_array_equal(kf.x_prior, [1.0, 2.0, 3.0, 4.0, 0.0, 0.0])
    kf.correct(model.C @ kf.x_prior[:4] + [0.5, -8.0])
    np.testing.assert_array_equal(kf.x, kf.x_post[:4])
    np.testing.assert_array_equal(kf.d, kf.x_post[4:])
    assert kf.d[0] > 0 and kf.d[1] < 0               # the offset is seen as a disturbance


def test_state_round_trip_and_errors(model):
    kf = KalmanFilter(model.A, model.B, model.C, Q=Q_STD ** 2, R=R_STD ** 2, mode="time_varying",
                      offset_free=True)
    kf.correct([1.0, 20.0])
    kf.predict([0.5, 0.1])
    kf.correct([0.5, 10.0])
    st = kf.get_state()
    assert set(st) == {"x_prior", "x_post", "P"}
    assert st["x_prior"] == kf.x_prior.tolist() and st["x_post"] == kf.x_post.tolist()
    assert st["P"] == kf.P.tolist() and isinstance(st["P"][0], list)
    other = KalmanFilter(model.A, model.B, model.C, Q=Q_STD ** 2, R=R_STD ** 2, mode="time_varying",
                         offset_free=True)
    buf = other.x_prior
    other.set_state(st)
    assert other.x_prior is buf                      # written in place (a caller's view stays valid)
    np.testing.assert_array_equal(other.x_prior, kf.x_prior)
    np.testing.assert_array_equal(other.x_post, kf.x_post)
    np.testing.assert_array_equal(other.P, kf.P)
    np.testing.assert_array_equal(other.predict([0.2, 0.3]), kf.predict([0.2, 0.3]))
    np.testing.assert_array_equal(other.P, kf.P)
    x_prior, x_post, P = other.check_state(st)
    np.testing.assert_array_equal(x_prior, st["x_prior"])
    np.testing.assert_array_equal(x_post, st["x_post"])
    np.testing.assert_array_equal(P, st["P"])
    # integer values (a hand-written or JSON state) are read as floats
    ints = {"x_prior": [1, 2, 3, 4, 5, 6], "x_post": [0] * 6, "P": np.eye(6, dtype=int).tolist()}
    assert all(a.dtype == np.float64 for a in other.check_state(ints))
    before = other.get_state()
    msg = r"Kalman state sizes x_prior \(%s\), x_post \(%s\), P \(%s\): expected \(6,\), \(6,\), \(6, 6\)"
    for bad, sizes in (({**st, "x_prior": st["x_prior"][:4]}, ("4,", "6,", "6, 6")),
                       ({**st, "x_post": st["x_post"] + [0.0]}, ("6,", "7,", "6, 6")),
                       ({**st, "P": st["P"][:5]}, ("6,", "6,", "5, 6"))):
        with pytest.raises(ValueError, match=msg % sizes):
            other.set_state(bad)
        assert other.get_state() == before           # nothing changed
