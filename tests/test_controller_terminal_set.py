"""Invariant set for tracking T (Eq. 17): invariance, admissibility, construction details."""
import time

import numpy as np
import pytest
from scipy.optimize import linprog

from fmu_controller.linear_model import synthetic_rcci_model
from fmu_controller.sliding import SlidingDesign
from fmu_controller.terminal_set import box_rows, remove_redundant, tracking_invariant_set

Y_LO, Y_HI = np.array([-5.0, 100.0]), np.array([25.0, 1200.0])
U_LO, U_HI = np.array([20.0, 15.0]), np.array([60.0, 24.0])


@pytest.fixture(scope="module")
def setup():
    model = synthetic_rcci_model()
    design = SlidingDesign(model.A, model.B, model.C, [-0.5, -0.5])
    Fx, fx = box_rows(Y_LO - model.y0, Y_HI - model.y0, model.C)
    Fu, fu = box_rows(U_LO - model.u0, U_HI - model.u0)
    t0 = time.perf_counter()
    T = tracking_invariant_set(design, Fx, fx, Fu, fu, lam=0.99)
    dt = time.perf_counter() - t0
    print(f"\nterminal set: {dt * 1e3:.0f} ms, {T.iterations} iterations, {T.n_rows} rows "
          f"({T.rows_before_reduction} before reduction), invariance violation {T.invariance_violation:.2e}")
    return model, design, (Fx, fx, Fu, fu), T, dt


def hit_and_run(F, f, n_samples, rng, thin=5):
    """Uniform-ish samples of {w: F w <= f} by hit-and-run from the Chebyshev centre."""
    norms = np.linalg.norm(F, axis=1)
    d = F.shape[1]
    res = linprog(np.r_[np.zeros(d), -1.0], A_ub=np.hstack([F, norms[:, None]]), b_ub=f,
                  bounds=[(None, None)] * d + [(0, None)], method="highs")
    w = res.x[:d]
    out = np.empty((n_samples, d))
    k = 0
    for i in range(n_samples * thin):
        u = rng.normal(size=d)
        u /= np.linalg.norm(u)
        a = F @ u
        slack = f - F @ w
        with np.errstate(divide="ignore"):
            t = slack / a
        tmax = np.min(t[a > 1e-14])
        tmin = np.max(t[a < -1e-14])
        w = w + rng.uniform(tmin, tmax) * u
        if i % thin == thin - 1:
            out[k] = w
            k += 1
    return out


def test_time_and_size(setup):
    _, _, _, T, dt = setup
    assert dt < 5.0
    assert T.n_rows > 0 and T.iterations >= 1
    np.testing.assert_allclose(np.linalg.norm(T.F, axis=1), 1.0, atol=1e-12)   # normalised, no zero rows
    assert T.invariance_violation < 1e-7 and T.admissibility_violation < 1e-7


def test_invariance_on_10000_random_points(setup):
    model, design, _, T, _ = setup
    W = hit_and_run(T.F, T.f, 10_000, np.random.default_rng(1))
    assert np.all(T.F @ W.T <= T.f[:, None] + 1e-9)              # samples are in T
    Wn = design.A_eq @ W.T
    viol_T = np.max(T.F @ Wn - T.f[:, None])
    viol_W = np.max(T.W_eq.F @ W.T - T.W_eq.f[:, None])
    print(f"\nmax violation over 10,000 samples: A_eq w in T {viol_T:.2e}, w in W_eq {viol_W:.2e}")
    assert viol_T <= 1e-9
    assert viol_W <= 1e-9
    # W_eq in the original terms: outputs and terminal-law inputs inside their boxes
    x, yt = W[:, :4], W[:, 4:]
    y = x @ model.C.T + model.y0
    u = x @ design.K.T + yt @ design.L.T + model.u0
    assert np.all(y >= Y_LO - 1e-9) and np.all(y <= Y_HI + 1e-9)
    assert np.all(u >= U_LO - 1e-9) and np.all(u <= U_HI + 1e-9)


def test_many_steps_stay_inside(setup):
    _, design, _, T, _ = setup
    W = hit_and_run(T.F, T.f, 200, np.random.default_rng(2)).T
    for _ in range(60):
        W = design.A_eq @ W
        assert np.max(T.F @ W - T.f[:, None]) <= 1e-9
        assert np.max(T.W_eq.F @ W - T.W_eq.f[:, None]) <= 1e-9


def test_no_redundant_rows(setup):
    _, _, _, T, _ = setup
    F, f = T.F, T.f
    for i in range(F.shape[0]):
        keep = np.arange(F.shape[0]) != i
        res = linprog(-F[i], A_ub=np.vstack([F[keep], F[i]]), b_ub=np.r_[f[keep], f[i] + 1.0],
                      bounds=(None, None), method="highs")
        assert -res.fun > f[i] + 1e-7, f"row {i} is redundant"


def test_lambda_effect_and_errors(setup):
    _, design, (Fx, fx, Fu, fu), T, _ = setup
    T9 = tracking_invariant_set(design, Fx, fx, Fu, fu, lam=0.9)
    assert T9.iterations <= T.iterations
    with pytest.raises(RuntimeError, match="max_iter"):
        tracking_invariant_set(design, Fx, fx, Fu, fu, lam=0.99, max_iter=1)
    with pytest.raises(ValueError, match="lam"):
        tracking_invariant_set(design, Fx, fx, Fu, fu, lam=1.0)


def test_remove_redundant_lp_fallback_matches_daqp():
    rng = np.random.default_rng(3)
    F = rng.normal(size=(40, 3)) * [1, 100, 0.01]
    f = rng.uniform(1, 2, size=40)
    F = np.vstack([F, F[:5], np.zeros((2, 3))])          # duplicates and zero rows
    f = np.r_[f, f[:5] + 0.5, [1.0, 1.0]]
    F1, f1 = remove_redundant(F, f, use_daqp=True)
    F2, f2 = remove_redundant(F, f, use_daqp=False)
    key = lambda A, b: sorted(map(tuple, np.round(np.c_[A, b], 8)))
    assert key(F1, f1) == key(F2, f2)
