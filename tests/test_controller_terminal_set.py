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


def test_maximal_as_the_review_did(setup):
    """Maximality: sample O_0 = W_eq ∩ S_lam (the admissible start points of the terminal law), simulate
    w+ = A_eq w for 300 steps; the points whose trajectory stays in W_eq are exactly those in T.
    Non-triviality: a good share of O_0 is in T, and a good share is not (the test can tell)."""
    _, design, _, T, _ = setup
    n = design.n
    S = T.steady_state
    F0 = np.vstack([T.W_eq.F, np.hstack([np.zeros((S.n_rows, n)), S.F])])
    f0 = np.r_[T.W_eq.f, S.f]
    # as the review: states near the steady state of a random y~ (scales of CA50 [CAD], T_soc [K],
    # P_soc [kPa], IMEP [kPa]), kept when in O_0; O_0 itself is very long in T_soc and P_soc
    rng = np.random.default_rng(4)
    Y = rng.uniform([-8.0, -160.0], [6.0, 280.0], size=(20_000, design.m))
    X = Y @ design.Mx.T + rng.normal(size=(20_000, n)) * [10.0, 2000.0, 20_000.0, 200.0]
    W = np.hstack([X, Y])
    W = W[np.all(W @ F0.T <= f0, axis=1)].T
    assert W.shape[1] >= 200
    in_T = T.max_violation(W)
    clear = np.abs(in_T) > 1e-6                   # leave out points on T's boundary (float ties)
    stays = np.ones(W.shape[1], bool)
    Wk = W.copy()
    for _ in range(300):
        stays &= T.W_eq.max_violation(Wk) <= 1e-9
        Wk = design.A_eq @ Wk
    inside = in_T <= 0
    print(f"\nmaximality: {int(stays.sum())} of {W.shape[1]} samples of W_eq ∩ S_lam stay admissible for "
          f"300 steps, {int(inside.sum())} are in T, {int((~clear).sum())} on the boundary")
    assert clear.sum() >= 0.95 * W.shape[1]
    np.testing.assert_array_equal(stays[clear], inside[clear])
    assert 0.2 * W.shape[1] < inside.sum() < 0.95 * W.shape[1]


def test_every_lambda_contracted_steady_state_is_in_T(setup):
    """Non-triviality: for any y~ of the lam-contracted steady-state set, the steady state the terminal
    law reaches, [Mx y~; y~], is in T (a merely invariant, tiny set around the origin would fail)."""
    _, design, _, T, _ = setup
    S = T.steady_state
    Y = hit_and_run(S.F, S.f, 300, np.random.default_rng(5)).T
    Ws = np.vstack([design.Mx @ Y, Y])
    assert np.max(T.max_violation(Ws)) <= 1e-9
    # the extreme ones reach S's boundary: the y~ extent of T is all of S (not a shrunken copy)
    to_y = np.hstack([np.zeros((design.m, design.n)), np.eye(design.m)])
    for i in range(S.n_rows):
        over_T = linprog(-S.F[i] @ to_y, A_ub=T.F, b_ub=T.f, bounds=(None, None), method="highs")
        over_S = linprog(-S.F[i], A_ub=S.F, b_ub=S.f, bounds=(None, None), method="highs")
        assert over_T.fun == pytest.approx(over_S.fun, abs=1e-7)


def test_smaller_lambda_gives_a_subset(setup):
    """T(0.9) ⊆ T(0.99): every row of T(0.99) holds on all of T(0.9) (one LP per row), and T(0.9) is
    strictly smaller (some y~ of T(0.99) is not in T(0.9))."""
    _, design, (Fx, fx, Fu, fu), T, _ = setup
    T9 = tracking_invariant_set(design, Fx, fx, Fu, fu, lam=0.9)
    worst = max(-linprog(-T.F[j], A_ub=T9.F, b_ub=T9.f, bounds=(None, None), method="highs").fun - T.f[j]
                for j in range(T.n_rows))
    assert worst <= 1e-7
    W = hit_and_run(T.F, T.f, 300, np.random.default_rng(6)).T
    assert np.any(T9.max_violation(W) > 1e-6)
