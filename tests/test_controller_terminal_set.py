"""Invariant set for tracking T (Eq. 17): invariance, admissibility, construction details."""
import time

import daqp
import numpy as np
import pytest
from scipy.optimize import linprog

from fmu_controller.terminal_set import box_rows, remove_redundant, tracking_invariant_set


@pytest.fixture(scope="module")
def setup(pssc_base):
    """The terminal set of the default boxes built here (timed), with the model, design and rows."""
    model, design = pssc_base.model, pssc_base.design
    Fx, fx = box_rows(pssc_base.y_lo - model.y0, pssc_base.y_hi - model.y0, model.C)
    Fu, fu = box_rows(pssc_base.u_lo - model.u0, pssc_base.u_hi - model.u0)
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


def test_invariance_on_10000_random_points(setup, pssc_base):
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
    assert np.all(y >= pssc_base.y_lo - 1e-9) and np.all(y <= pssc_base.y_hi + 1e-9)
    assert np.all(u >= pssc_base.u_lo - 1e-9) and np.all(u <= pssc_base.u_hi + 1e-9)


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


# -- building blocks and error paths (fast unit checks; they also kill terminal_set.py's mutants) ----
def test_polytope_basics():
    from fmu_controller.terminal_set import Polytope
    P = Polytope([[1, 0], [0, 1], [-1, -1]], [1, 2, 0])           # ints are taken as floats
    assert P.F.dtype == float and P.f.dtype == float
    assert P.n_rows == 3 and P.dim == 2
    assert P.contains([1.0, 1.0]) and P.contains([1.0 + 1e-10, 1.0])    # default tol 1e-9
    assert not P.contains([1.0 + 1e-8, 1.0]) and P.contains([1.0 + 1e-8, 1.0], tol=1e-7)
    assert not P.contains([1.0, -1.5])
    assert P.max_violation([1.5, 0.0]) == pytest.approx(0.5)
    np.testing.assert_allclose(P.max_violation(np.array([[1.5, 0.0], [0.0, 3.0]]).T), [0.5, 1.0])
    assert Polytope([1.0, 2.0], [3.0]).F.shape == (1, 2)                   # one row
    with pytest.raises(ValueError, match="Polytope: F has 3 rows but f has 2"):
        Polytope(np.eye(3), [1.0, 1.0])


def test_chebyshev_center():
    from fmu_controller.terminal_set import Polytope
    c, r = Polytope(*box_rows([-1.0, 2.0], [3.0, 4.0])).chebyshev_center()   # 4 x 2 box
    assert 0.0 - 1e-9 <= c[0] <= 2.0 + 1e-9 and c[1] == pytest.approx(3.0)   # (x not unique)
    assert r == pytest.approx(1.0)
    c, r = Polytope([[2.0, 0.0], [0.0, 3.0], [-1.0, -1.0]], [2.0, 3.0, 0.0]).chebyshev_center()
    assert r == pytest.approx(2.0 - np.sqrt(2.0))          # in-radius of the triangle, rows unnormalised
    _, r = Polytope([[1.0, 0.0]], [0.0]).chebyshev_center()                # unbounded: radius capped
    assert r == pytest.approx(1e6)
    _, r = Polytope([[1.0, 0.0], [-1.0, 0.0]], [0.0, -1.0]).chebyshev_center()   # empty: 1 <= x <= 0
    assert r == pytest.approx(-0.5)
    c, r = Polytope([[1.0, 0.0], [0.0, 0.0]], [1.0, -1.0]).chebyshev_center()    # 0 <= -1: LP infeasible
    assert r == -np.inf and np.all(np.isnan(c)) and c.shape == (2,)


def test_box_rows():
    F, f = box_rows([-1.0, -np.inf], [2.0, 3.0])
    np.testing.assert_array_equal(F, [[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0]])
    np.testing.assert_array_equal(f, [2.0, 1.0, 3.0])
    F, f = box_rows([-np.inf], [np.inf], [[1.0, 2.0]])
    assert F.shape == (0, 2) and f.shape == (0,)
    F, f = box_rows(0.0, 1.0, [2.0, 3.0])                                   # lo <= 2 v0 + 3 v1 <= 1
    np.testing.assert_array_equal(F, [[2.0, 3.0], [-2.0, -3.0]])
    np.testing.assert_array_equal(f, [1.0, -0.0])


def test_normalise_rows():
    from fmu_controller.terminal_set import normalise_rows
    F, f = normalise_rows([[3.0, 4.0], [0.0, 0.0], [0.0, 1e-13], [0.0, 2e-12]], [10.0, 1.0, -1e-10, 1.0])
    np.testing.assert_allclose(F, [[0.6, 0.8], [0.0, 1.0]])
    np.testing.assert_allclose(f, [2.0, 0.5e12])
    F, f = normalise_rows([[0.0, 0.0]], [-1e-10])                        # a zero row 0 <= -1e-10: rounding
    assert F.shape == (0, 2)
    with pytest.raises(ValueError, match="constraint set is empty: a zero row has a negative right-hand side"):
        normalise_rows([[1.0, 0.0], [0.0, 0.0]], [1.0, -1e-8])
    F, f = normalise_rows([[1.0, 0.0], [1e-3, 0.0]], [1.0, 1.0], zero_tol=1e-2)
    assert F.shape == (1, 2)


def test_lp_max_statuses(monkeypatch):
    from types import SimpleNamespace

    from fmu_controller import terminal_set as ts
    val, st = ts.lp_max(np.array([1.0, 1.0]), np.eye(2), np.array([1.0, 2.0]))
    assert st == 0 and val == pytest.approx(3.0)
    assert ts.lp_max(np.array([1.0, 0.0]), np.array([[0.0, 1.0]]), np.array([1.0])) == (np.inf, 3)
    assert ts.lp_max(np.array([1.0, 0.0]), np.array([[1.0, 0.0], [-1.0, 0.0]]),
                      np.array([0.0, -1.0])) == (-np.inf, 2)
    monkeypatch.setattr(ts, "linprog", lambda *a, **k: SimpleNamespace(status=1, message="iteration limit"))
    with pytest.raises(RuntimeError, match="HiGHS LP failed: iteration limit"):
        ts.lp_max(np.array([1.0, 0.0]), np.eye(2), np.ones(2))


def lp_redundant_rows(F, f):
    """Indices of rows implied by the others (one LP each)."""
    out = []
    for i in range(F.shape[0]):
        keep = np.arange(F.shape[0]) != i
        res = linprog(-F[i], A_ub=np.vstack([F[keep], F[i]]), b_ub=np.r_[f[keep], f[i] + 1.0],
                      bounds=(None, None), method="highs")
        if -res.fun <= f[i] + 1e-9:
            out.append(i)
    return out


def test_remove_redundant_keeps_exactly_the_facets(monkeypatch):
    """A square with redundant and duplicate rows reduces to its 4 facets, on both paths; rows that
    minrep wrongly calls redundant are kept (each drop is confirmed by an LP); an unbounded set (no
    bounding box for minrep) and an empty input go through the LP path."""
    F = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0], [1.0, 1.0], [2.0, 0.0], [1.0, 0.0],
                  [0.0, 0.0], [1.0, 1e-11]])
    f = np.array([1.0, 1.0, 1.0, 1.0, 3.0, 2.0, 1.5, 0.5, 1.0])
    key = lambda A, b: sorted(map(tuple, np.round(np.c_[A, b], 8)))
    square = key([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]], [1.0, 1.0, 1.0, 1.0])
    for use_daqp in (True, False):
        F1, f1 = remove_redundant(F, f, use_daqp=use_daqp)
        assert key(F1, f1) == square
        assert remove_redundant(F, f, use_daqp=use_daqp, tol=0.6)[0].shape[0] == 4
    # the tightest of duplicate rows is kept, whatever their order
    F1, f1 = remove_redundant(F[[6, 5, 0, 1, 2, 3]], f[[6, 5, 0, 1, 2, 3]])
    assert key(F1, f1) == square
    # a faulty minrep (every row "redundant"): the LP confirmation keeps the facets (the set is the same)
    monkeypatch.setattr(daqp, "minrep", lambda A, b: np.ones(A.shape[0], int))
    F1, f1 = remove_redundant(F, f)
    assert set(square) <= set(key(F1, f1)) and F1.shape[0] < 7
    np.testing.assert_allclose(np.linalg.norm(F1, axis=1), 1.0)
    # unbounded (a half-strip): the same result as the LP path
    Fu, fu = F[[0, 2, 3, 4]], f[[0, 2, 3, 4]]
    F1, f1 = remove_redundant(Fu, fu)
    assert key(F1, f1) == key(*remove_redundant(Fu, fu, use_daqp=False)) == key(Fu[:3], fu[:3])
    F0, f0 = remove_redundant(np.zeros((2, 3)), [1.0, 1.0])
    assert F0.shape == (0, 3) and f0.shape == (0,)


def test_tolerance_of_the_redundancy_lp(monkeypatch):
    """A row that cuts less than tol * max(1, |f_i|) (normalised rows) off the set of the others is
    dropped as redundant, one that cuts more is kept: on the LP path and in the LP that confirms a
    row minrep drops (here a minrep that drops the corner row x + y <= f)."""
    F = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0], [1.0, 1.0]])
    corner = lambda A, b: np.all(np.abs(A) > 1e-9, axis=1).astype(int)
    for scale in (0.1, 1.0, 10.0):
        f = scale * np.array([1.0, 1.0, 1.0, 1.0, 2.0 - 1e-3])    # cuts 1e-3 * scale off the corner
        cut = 1e-3 * scale / np.sqrt(2)                             # in the normalised row's units
        rel = cut / max(1.0, f[4] / np.sqrt(2))
        for faulty in (False, True):
            with monkeypatch.context() as mp:
                if faulty:
                    mp.setattr(daqp, "minrep", corner)
                assert remove_redundant(F, f, use_daqp=faulty, tol=0.9 * rel)[0].shape[0] == 5
                assert remove_redundant(F, f, use_daqp=faulty, tol=1.1 * rel)[0].shape[0] == 4


def test_construction_errors(setup):
    from fmu_controller.sliding import SlidingDesign as SD
    model, design, (Fx, fx, Fu, fu), _, _ = setup
    for lam in (0.0, 1.0, -0.5, float("nan")):
        with pytest.raises(ValueError, match=r"lam \(lambda\) must be in \(0, 1\), got "):
            tracking_invariant_set(design, Fx, fx, Fu, fu, lam=lam)
    # a non-minimum-phase model: zero of (z - 1.3) / ..., A + B K has spectral radius 1.3
    nmp = SD(np.diag([0.5, 0.9]), [[1.0], [1.0]], [[1.0, -0.5]], [0.0], require_stable_zero_dynamics=False)
    with pytest.raises(ValueError, match=r"A \+ B K is not stable \(spectral radius 1.3\); the invariant set "
                                         "is not finitely determined"):
        tracking_invariant_set(nmp, [[1.0], [-1.0]], [1.0, 1.0], [[1.0], [-1.0]], [1.0, 1.0])
    with pytest.raises(ValueError, match=r"fx must be finite, got \[.*nan"):
        tracking_invariant_set(design, Fx, np.r_[fx[:-1], np.nan], Fu, fu)
    with pytest.raises(ValueError, match=r"fu must be finite, got \[.*inf"):
        tracking_invariant_set(design, Fx, fx, Fu, np.r_[fu[:-1], np.inf])
    # CA50 in [op + 1, op - 1] (deviation): no steady state at all
    Fe, fe = box_rows([1.0, -100.0], [-1.0, 100.0], model.C)
    with pytest.raises(ValueError, match="no admissible steady state: the steady-state constraint set is "
                                         "empty or flat"):
        tracking_invariant_set(design, Fe, fe, Fu, fu)
    with pytest.raises(RuntimeError, match=r"Gilbert-Tan did not converge within max_iter=2 iterations "
                                           r"\(\d+ rows\); try a smaller lam"):
        tracking_invariant_set(design, Fx, fx, Fu, fu, lam=0.99, max_iter=2)
    # the check: with a negative tolerance the (exact) set fails it, saying by how much
    with pytest.raises(RuntimeError, match=r"terminal set check failed: A_eq T ⊆ T violated by .*, "
                                           r"T ⊆ W_eq violated by "):
        tracking_invariant_set(design, Fx, fx, Fu, fu, check_tol=-1.0)


def test_statistics_and_steady_state_rows(setup):
    """The set records its construction; its steady-state rows are S contracted by lam around the
    operating point (Fx Mx y <= lam fx, Fu Mu y <= lam fu); W_eq is Eq. 15's rows normalised."""
    model, design, (Fx, fx, Fu, fu), T, _ = setup
    assert T.lam == 0.99 and isinstance(T.lam, float)
    assert T.A_eq is design.A_eq
    assert T.rows_before_reduction > T.n_rows and 1 <= T.iterations < 100
    assert 0.0 < T.compute_time < 5.0
    Sy = np.vstack([Fx @ design.Mx, Fu @ design.Mu])
    norms = np.linalg.norm(Sy, axis=1)
    np.testing.assert_allclose(T.steady_state.F, Sy / norms[:, None], rtol=1e-12)
    np.testing.assert_allclose(T.steady_state.f, 0.99 * np.r_[fx, fu] / norms, rtol=1e-12)
    H0 = np.vstack([np.hstack([Fx, np.zeros((Fx.shape[0], 2))]), np.hstack([Fu @ design.K, Fu @ design.L])])
    hn = np.linalg.norm(H0, axis=1)
    np.testing.assert_allclose(T.W_eq.F, H0 / hn[:, None], rtol=1e-12)
    np.testing.assert_allclose(T.W_eq.f, np.r_[fx, fu] / hn, rtol=1e-12)
    T0 = tracking_invariant_set(design, Fx, fx, Fu, fu, check=False)
    assert np.isnan(T0.invariance_violation) and np.isnan(T0.admissibility_violation)
    np.testing.assert_array_equal(T0.F, T.F)
    np.testing.assert_array_equal(T0.f, T.f)
    # nested lists are taken as the arrays (flat ones reshaped to rows of length n and m)
    T1 = tracking_invariant_set(design, Fx.ravel().tolist(), fx.tolist(), Fu.ravel().tolist(), fu.tolist())
    np.testing.assert_allclose(T1.F, T.F, rtol=1e-12)
    np.testing.assert_allclose(T1.f, T.f, rtol=1e-12)


def test_operating_point_on_the_boundary_contracts_to_the_chebyshev_centre(setup, pssc_base):
    """CA50 >= its operating-point value (deviation 0 on the boundary): the steady-state rows are
    contracted around the Chebyshev centre y_c of the steady-state set, not the origin:
    S_lam = {y : S y <= lam s + (1 - lam) S y_c}, and T is still invariant and admissible."""
    from fmu_controller.terminal_set import Polytope, normalise_rows
    model, design, (_, _, Fu, fu), _, _ = setup
    Fx, fx = box_rows(np.array([0.0, pssc_base.y_lo[1]]) - [0.0, model.y0[1]], pssc_base.y_hi - model.y0, model.C)
    T = tracking_invariant_set(design, Fx, fx, Fu, fu, lam=0.9)
    Sy, sy = normalise_rows(np.vstack([Fx @ design.Mx, Fu @ design.Mu]), np.r_[fx, fu])
    yc, r = Polytope(Sy, sy).chebyshev_center()
    assert r > 1.0 and yc[0] > 1.0                  # strictly inside, CA50 away from the boundary
    np.testing.assert_allclose(T.steady_state.F, Sy, rtol=1e-12)
    np.testing.assert_allclose(T.steady_state.f, 0.9 * sy + 0.1 * Sy @ yc, rtol=1e-9, atol=1e-9)
    assert T.steady_state.contains(yc) and not T.steady_state.contains(np.zeros(2))
    assert T.invariance_violation < 1e-7 and T.admissibility_violation < 1e-7


def test_defaults_of_the_construction(setup, monkeypatch):
    """Defaults that decide the result: the check (1e-6) fails a set built with a coarse termination
    tolerance; daqp's minrep reduces by default; a slowly rotating mode hits the default cap of 100
    Gilbert-Tan iterations; a spectral radius of exactly 1 is refused."""
    from fmu_controller.sliding import SlidingDesign as SD
    model, design, (Fx, fx, Fu, fu), T, _ = setup
    with pytest.raises(RuntimeError, match=r"terminal set check failed: A_eq T ⊆ T violated by 0\.1"):
        tracking_invariant_set(design, Fx, fx, Fu, fu, tol=1e-2)    # stops early: violation 0.1 > 1e-6
    calls = []
    real = daqp.minrep
    monkeypatch.setattr(daqp, "minrep", lambda A, b: calls.append(len(b)) or real(A, b))
    T1 = tracking_invariant_set(design, Fx, fx, Fu, fu)
    assert calls and T1.n_rows == T.n_rows
    # eta+ = 0.999 R(0.05) eta + ...: the rows keep turning, no finite determination within 100 steps
    th = 0.05
    A = np.zeros((3, 3))
    A[:2, :2] = 0.999 * np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    A[:2, 2], A[2] = [0.1, 0.0], [1.0, 0.5, 0.5]
    B, C = np.array([[0.0], [0.0], [1.0]]), np.array([[0.0, 0.0, 1.0]])
    slow = SD(A, B, C, [-0.5])
    with pytest.raises(RuntimeError, match=r"^Gilbert-Tan did not converge within max_iter=100 iterations"):
        tracking_invariant_set(slow, *box_rows([-1.0], [1.0], C), *box_rows([-1.0], [1.0]))
    # a zero of the plant at exactly 1 (A + B K has spectral radius 1.0): not finitely determined
    unit = SD(np.diag([0.5, 0.9]), [[1.0], [1.0]], [[1.0, -0.2]], [0.0], require_stable_zero_dynamics=False)
    assert unit.rho_cl == 1.0
    with pytest.raises(ValueError, match=r"A \+ B K is not stable \(spectral radius 1\)"):
        tracking_invariant_set(unit, [[1.0], [-1.0]], [1.0, 1.0], [[1.0], [-1.0]], [1.0, 1.0])


def test_rows_are_float_and_the_boundary_is_inside():
    """box_rows gives float rows for integer bounds and matrices; a point on a facet is contained
    even with tol = 0 (F v <= f, not <)."""
    from fmu_controller.terminal_set import Polytope
    for lo, hi, M in (([0], [np.inf], None), ([-np.inf], [1], None), ([0], [1], [[2, 3]])):
        F, f = box_rows(lo, hi, M)
        assert F.dtype == np.float64 and f.dtype == np.float64
    P = Polytope(*box_rows([0.0, 0.0], [1.0, 1.0]))
    assert P.contains([1.0, 0.5], tol=0.0) and P.contains([0.0, 0.0], tol=0.0)
    assert not P.contains([1.0 + 1e-15 * 4, 0.5], tol=0.0)


def test_right_hand_sides_as_columns(setup):
    """fx and fu given as column vectors are flattened: the same set."""
    _, design, (Fx, fx, Fu, fu), T, _ = setup
    Tc = tracking_invariant_set(design, Fx, fx[:, None], Fu, fu[:, None])
    np.testing.assert_array_equal(Tc.F, T.F)
    np.testing.assert_array_equal(Tc.f, T.f)


def test_contraction_centre_is_the_operating_point_only_strictly_inside(setup):
    """The steady-state rows contract to the operating point (y~ = 0) when it is more than 1e-9 inside
    every bound, however asymmetric the box; otherwise to the Chebyshev centre, which may be small (a
    radius below 1 is fine) but not flat; fewer output rows (IMEP unbounded above) work alike."""
    from fmu_controller.terminal_set import Polytope, normalise_rows
    model, design, (_, _, Fu, fu), _, _ = setup
    C = model.C

    def steady(lo, hi, lam=0.9):
        Fx, fx = box_rows(lo, hi, C)
        T = tracking_invariant_set(design, Fx, fx, Fu, fu, lam=lam)
        Sy, sy = normalise_rows(np.vstack([Fx @ design.Mx, Fu @ design.Mu]), np.r_[fx, fu])
        return T, Sy, sy
    for lo, hi in (([-1.0, -100.0], [5.0, 300.0]), ([-0.5, -400.0], [0.5, 300.0]), ([-1.0, -100.0], [5.0, np.inf])):
        T, Sy, sy = steady(lo, hi)
        assert Polytope(Sy, sy).chebyshev_center()[1] > 0.4
        np.testing.assert_allclose(T.steady_state.f, 0.9 * sy, rtol=1e-12)   # around y~ = 0
        assert T.invariance_violation < 1e-7 and T.W_eq.n_rows == len(sy) and T.lam == 0.9
    for lo, hi in (([-1.0, -100.0], [1e-9, 300.0]), ([0.2, -100.0], [0.6, 300.0])):
        T, Sy, sy = steady(lo, hi)
        yc, r = Polytope(Sy, sy).chebyshev_center()
        assert 0.0 < r < 1.0
        np.testing.assert_allclose(T.steady_state.f, 0.9 * sy + 0.1 * Sy @ yc, rtol=1e-9, atol=1e-12)
        assert T.invariance_violation < 1e-7
    with pytest.raises(ValueError, match="^no admissible steady state: the steady-state constraint set is "
                                         "empty or flat$"):
        steady([1.0, -100.0], [1.0, 300.0])                     # CA50 fixed: a flat set


def test_max_iter_counts_the_iterations(setup):
    """T.iterations Gilbert-Tan steps (the last one finds no violated row) are enough: max_iter =
    T.iterations gives the same set, one fewer fails."""
    _, design, (Fx, fx, Fu, fu), T, _ = setup
    k = T.iterations
    Tk = tracking_invariant_set(design, Fx, fx, Fu, fu, max_iter=k)
    assert Tk.iterations == k
    np.testing.assert_array_equal(Tk.F, T.F)
    with pytest.raises(RuntimeError, match=r"^Gilbert-Tan did not converge within max_iter=%d iterations" % (k - 1)):
        tracking_invariant_set(design, Fx, fx, Fu, fu, max_iter=k - 1)


def test_an_invariant_first_set_takes_one_iteration(setup):
    """Only output bounds: O_0 = W_eq ∩ S_lam is already invariant (C A_eq w is a convex combination of
    C x and y~), so one Gilbert-Tan step finds nothing to add: iterations = 1, max_iter = 1 suffices."""
    model, design, (Fx, fx, _, _), _, _ = setup
    T = tracking_invariant_set(design, Fx, fx, np.zeros((0, 2)), np.zeros(0), max_iter=1)
    assert T.iterations == 1 and T.rows_before_reduction == T.W_eq.n_rows + T.steady_state.n_rows
    assert T.invariance_violation < 1e-9


def test_unbounded_first_set_and_the_recorded_violations(setup, monkeypatch):
    """SOI unbounded (only FQ boxed): W_eq is unbounded, the Gilbert-Tan LPs that are unbounded count as
    violated rows, and T is still invariant and admissible; the recorded violations are the maxima over
    every row of T and of W_eq (one LP each); use_daqp_minrep=False reduces without minrep."""
    from fmu_controller import terminal_set as ts
    model, design, (Fx, fx, Fu, fu), T, _ = setup
    T1 = tracking_invariant_set(design, Fx, fx, Fu[2:], fu[2:])          # FQ rows only
    assert T1.invariance_violation < 1e-7 and T1.admissibility_violation < 1e-7
    assert T1.n_rows > T1.W_eq.n_rows and T1.iterations > 1
    W = hit_and_run(T1.F, T1.f, 200, np.random.default_rng(9)).T
    for _ in range(20):
        W = design.A_eq @ W
        assert np.max(T1.F @ W - T1.f[:, None]) <= 1e-8 * max(1.0, np.abs(W).max())
    # a coarse tolerance leaves a set that is not invariant; the check reports the worst row
    Tc = tracking_invariant_set(design, Fx, fx, Fu, fu, tol=1e-2, check_tol=1.0)
    FA = Tc.F @ design.A_eq
    inv = [ts.lp_max(FA[j], Tc.F, Tc.f)[0] - Tc.f[j] for j in range(Tc.n_rows)]
    adm = [ts.lp_max(Tc.W_eq.F[i], Tc.F, Tc.f)[0] - Tc.W_eq.f[i] for i in range(Tc.W_eq.n_rows)]
    assert Tc.invariance_violation == max(inv) > 0.05
    assert Tc.admissibility_violation == max(adm)
    for t in (T, T1):
        adm = [ts.lp_max(t.W_eq.F[i], t.F, t.f)[0] - t.W_eq.f[i] for i in range(t.W_eq.n_rows)]
        assert t.admissibility_violation == max(adm)
    monkeypatch.setattr(daqp, "minrep", lambda A, b: pytest.fail("minrep called"))
    T2 = tracking_invariant_set(design, Fx, fx, Fu, fu, use_daqp_minrep=False)
    assert T2.n_rows == T.n_rows


def test_cap_message_counts_the_rows(setup):
    import re
    _, design, (Fx, fx, Fu, fu), T, _ = setup
    with pytest.raises(RuntimeError) as err:
        tracking_invariant_set(design, Fx, fx, Fu, fu, max_iter=1)
    rows = int(re.search(r"\((\d+) rows\)", str(err.value)).group(1))
    assert rows > T.W_eq.n_rows + T.steady_state.n_rows                  # O_0 and the first added rows


def test_check_tolerance_is_a_strict_bound(setup, monkeypatch):
    """The check fails only for violations strictly above check_tol, for each recorded violation.

    The constructed set's own violations are round-off (1e-14, either may be the larger), so the
    admissibility case is made large on purpose: every check LP over a W_eq row reports 0.5 more.
    """
    from fmu_controller import terminal_set as ts
    _, design, (Fx, fx, Fu, fu), _, _ = setup
    Tc = tracking_invariant_set(design, Fx, fx, Fu, fu, tol=1e-2, check_tol=1.0)
    assert Tc.invariance_violation > 1e-6 > abs(Tc.admissibility_violation)
    tracking_invariant_set(design, Fx, fx, Fu, fu, tol=1e-2, check_tol=Tc.invariance_violation)
    with pytest.raises(RuntimeError, match="^terminal set check failed"):
        tracking_invariant_set(design, Fx, fx, Fu, fu, tol=1e-2,
                               check_tol=np.nextafter(Tc.invariance_violation, 0.0))

    real_lp, real_reduce, calls = ts.lp_max, ts.remove_redundant, {}

    def reduce(F, f, **kw):                       # the construction is over: count the check's LPs
        F, f = real_reduce(F, f, **kw)
        calls.update(n=0, rows=F.shape[0])
        return F, f

    def lp_max(c, F, f):                          # the check: F.shape[0] invariance LPs, then W_eq's
        val, st = real_lp(c, F, f)
        if "n" in calls:
            calls["n"] += 1
            val += 0.5 if calls["n"] > calls["rows"] else 0.0
        return val, st

    monkeypatch.setattr(ts, "remove_redundant", reduce)
    monkeypatch.setattr(ts, "lp_max", lp_max)
    calls.clear()
    Ta = tracking_invariant_set(design, Fx, fx, Fu, fu, check_tol=1.0)
    assert Ta.admissibility_violation > 0.49 and abs(Ta.invariance_violation) < 1e-6
    calls.clear()
    tracking_invariant_set(design, Fx, fx, Fu, fu, check_tol=Ta.admissibility_violation)
    calls.clear()
    with pytest.raises(RuntimeError, match="T ⊆ W_eq violated by 0.5"):
        tracking_invariant_set(design, Fx, fx, Fu, fu,
                               check_tol=np.nextafter(Ta.admissibility_violation, 0.0))


def test_polytope_shapes_and_the_radius_cap(monkeypatch):
    from fmu_controller.terminal_set import Polytope
    P = Polytope(np.eye(2), [[1.0], [2.0]])                          # a column f is flattened
    assert P.f.shape == (2,) and P.contains([1.0, 2.0]) and not P.contains([1.5, 0.0])
    with pytest.raises(ValueError, match="^Polytope: F has 3 rows but f has 2$"):
        Polytope(np.ones((3, 2)), [1.0, 1.0])
    assert Polytope([[1.0, 0.0]], [0.0]).chebyshev_center()[1] == 1e6   # unbounded: the cap, exactly
    calls = []
    real = daqp.minrep
    monkeypatch.setattr(daqp, "minrep", lambda A, b: calls.append(1) or real(A, b))
    remove_redundant(*box_rows([0.0, 0.0], [1.0, 1.0]))              # minrep by default
    assert calls


def test_normalise_rows_flattens_a_column_rhs():
    from fmu_controller.terminal_set import normalise_rows
    F, f = normalise_rows([[3.0, 4.0], [0.0, 2.0]], [[10.0], [1.0]])
    assert f.shape == (2,)
    np.testing.assert_allclose(f, [2.0, 0.5])


def test_normalise_rows_limits():
    """Rows of norm <= zero_tol are dropped (a norm equal to it too); a dropped row may have a
    right-hand side down to -1e-9 (rounding), below that the set is empty."""
    from fmu_controller.terminal_set import normalise_rows
    F, f = normalise_rows([[0.5, 0.0], [0.0, 1.0]], [1.0, 1.0], zero_tol=0.5)
    np.testing.assert_array_equal(F, [[0.0, 1.0]])
    F, f = normalise_rows([[0.0, 0.0], [0.0, 1.0]], [-1e-9, 1.0])
    assert F.shape == (1, 2)
    with pytest.raises(ValueError, match="^constraint set is empty: a zero row has a negative right-hand side$"):
        normalise_rows([[0.0, 0.0]], [-2e-9])


def _three_state_design():
    """w = [x1, x2, y~]: x1 is a dead state (x1+ = 0) that drives x2+ = 0.5 x1 + 0.9 x2 + 0.6 y~,
    u = y~; steady state x2 = 6 y~. Only the attributes the construction reads."""
    from types import SimpleNamespace
    A_eq = np.array([[0.0, 0.0, 0.0], [0.5, 0.9, 0.6], [0.0, 0.0, 1.0]])
    return SimpleNamespace(n=2, m=1, rho_cl=0.9, K=np.zeros((1, 2)), L=np.eye(1), A_eq=A_eq,
                           Mx=np.array([[0.0], [6.0]]), Mu=np.eye(1))


THREE_STATE_FX = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])   # |x1| first
THREE_STATE_FU = (np.array([[1.0], [-1.0]]), np.array([1.0, 1.0]))


def test_gilbert_tan_skips_a_vanishing_row_and_adds_rows_beyond_the_tolerance():
    """The dead state's rows vanish under A_eq: the rows after them are still examined. A candidate
    row is added when violated by more than tol * max(1, |h|) (h of the normalised row, here 0.84):
    its violation 0.42 lies between tol = 0.3 and 0.5, so 0.3 adds it and 0.5 does not."""
    design, (Fu, fu) = _three_state_design(), THREE_STATE_FU
    fx = np.ones(4)
    w_star = np.array([1.0, 1.0, 0.16])               # in W_eq ∩ S, its successor has x2 = 1.496
    T = tracking_invariant_set(design, THREE_STATE_FX, fx, Fu, fu)
    assert T.iterations == 2 and T.invariance_violation < 1e-9 and not T.contains(w_star)
    T3 = tracking_invariant_set(design, THREE_STATE_FX, fx, Fu, fu, tol=0.3, check=False)
    assert T3.iterations == 2 and not T3.contains(w_star)
    T5 = tracking_invariant_set(design, THREE_STATE_FX, fx, Fu, fu, tol=0.5, check=False)
    assert T5.iterations == 1 and T5.contains(w_star)


def test_invariance_check_covers_every_row():
    """The recorded invariance violation is the maximum over all rows of T, found here (0.094) in a
    row after the first F.shape[1] ones."""
    design, (Fu, fu) = _three_state_design(), THREE_STATE_FU
    T = tracking_invariant_set(design, THREE_STATE_FX, np.array([1.0, 1.0, 10.0, 1.0]), Fu, fu,
                               tol=0.3, check_tol=1.0)
    FA = T.F @ T.A_eq
    per_row = [-linprog(-FA[j], A_ub=T.F, b_ub=T.f, bounds=(None, None), method="highs").fun - T.f[j]
               for j in range(T.F.shape[0])]
    assert int(np.argmax(per_row)) >= T.F.shape[1]
    assert max(per_row[:T.F.shape[1]]) < max(per_row) - 0.05
    assert T.invariance_violation == pytest.approx(max(per_row), abs=1e-9)
