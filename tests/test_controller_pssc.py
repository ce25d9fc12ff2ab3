"""PSSC (Eq. 20): N = 1 equals the DSMC, QP/SOCP and solver backends agree."""
import numpy as np
import pytest
import qpsolvers

from fmu_controller.pssc import PSSC
from fmu_controller.sliding import SlidingDesign
from fmu_controller.terminal_set import box_rows, tracking_invariant_set


def daqp_models(monkeypatch, update=None, solve=None):
    """Make every ``daqp.Model`` from now on pass its calls to a real one, except ``update(**kw)`` and
    ``solve(real model)`` where given (a solver verdict on demand)."""
    import daqp

    class Model(daqp.Model):
        def update(self, **kw):
            return super().update(**kw) if update is None else update(**kw)

        def solve(self):
            return super().solve() if solve is None else solve(super())
    monkeypatch.setattr(daqp, "Model", Model)


def clarabel_solvers(monkeypatch, update=None, solve=None):
    """Make every ``clarabel.DefaultSolver`` from now on pass its calls to a real one, except
    ``update(**kw)`` and ``solve(real solver)`` where given; returns the list of solvers built."""
    import clarabel
    real, built = clarabel.DefaultSolver, []

    class Solver:
        def __init__(self, *args):
            self.inner = real(*args)
            built.append(self)

        def update(self, **kw):
            return self.inner.update(**kw) if update is None else update(**kw)

        def solve(self):
            return self.inner.solve() if solve is None else solve(self.inner)
    monkeypatch.setattr(clarabel, "DefaultSolver", Solver)
    return built


def near_steady_states(model, design, rng, k):
    """States near the steady states of moderate references (constraints inactive for N = 1)."""
    out = []
    for _ in range(k):
        yt = rng.uniform([-2.0, -60.0], [2.0, 60.0])
        x = design.Mx @ yt + rng.normal(size=4) * [0.3, 3.0, 10.0, 3.0]
        yd = yt + rng.uniform([-0.5, -10.0], [0.5, 10.0])
        out.append((x, yd))
    return out


@pytest.mark.parametrize("objective,solver", [("qp", "daqp"), ("socp", "clarabel"), ("qp", "clarabel")])
def test_N1_inactive_constraints_equals_dsmc(pssc_base, objective, solver):
    model, design, T, make = pssc_base
    P = make(N=1, objective=objective, solver=solver)
    rng = np.random.default_rng(0)
    for x, yd in near_steady_states(model, design, rng, 25):
        r = P.solve(x, yd)
        assert r.ok, r.message
        u_dsmc = design.u_eq(x, yd, yd)                       # Eq. 7, H(k) = H(k+1) = y_d
        # constraints must be inactive for the comparison to apply
        x1 = model.A @ x + model.B @ u_dsmc
        assert T.contains(np.r_[x1, yd], tol=-1e-6)
        assert np.all(u_dsmc > pssc_base.u_lo - model.u0) and np.all(u_dsmc < pssc_base.u_hi - model.u0)
        np.testing.assert_allclose(r.u, u_dsmc, atol=1e-6, rtol=0)
        np.testing.assert_allclose(r.y_tilde, yd, atol=1e-6)
        np.testing.assert_allclose(P.xi_sequence(x, r.U, r.y_tilde), 0.0, atol=1e-6)


def test_paper_indexing_is_ill_posed_for_N1(pssc_base):
    """With the paper's Xi(k+1) (closed by the terminal law) the N = 1 cost has no u(k) term:
    every u(k) keeping [x(k+1); y~] in T is optimal, so 'PSSC = DSMC' cannot follow from it."""
    model, design, T, make = pssc_base
    x, yd = np.zeros(4), np.array([1.0, 20.0])
    u_dsmc = design.u_eq(x, yd)
    for du in ([0.5, 0.0], [0.0, 0.05]):
        u = u_dsmc + du
        x1 = model.A @ x + model.B @ u
        xi_k1 = design.xi(x1, design.K @ x1 + design.L @ yd, yd)   # paper's xi(k+1), terminal-law closure
        np.testing.assert_allclose(xi_k1, 0.0, atol=1e-9)
        assert T.contains(np.r_[x1, yd])                           # still feasible, same cost


def scenarios(model, design):
    """(x, y_d) pairs with active input/terminal constraints and inadmissible targets."""
    rng = np.random.default_rng(5)
    out = [(np.zeros(4), np.array([-1.0, 340.0])),     # IMEP 900: FQ_max binds
           (np.zeros(4), np.array([5.0, -160.0])),     # IMEP 400, CA50 12
           (np.zeros(4), np.array([3.0, 150.0])),
           (design.Mx @ np.array([0.0, 220.0]), np.array([2.0, -150.0])),   # big load steps:
           (design.Mx @ np.array([2.0, -100.0]), np.array([-2.0, 230.0])),  # inputs saturate
           (design.Mx @ np.array([0.0, 0.0]) + [2.0, 40.0, 150.0, 40.0], np.array([0.0, 0.0]))]
    for _ in range(8):
        yt = rng.uniform([-2.0, -80.0], [2.0, 150.0])
        out.append((design.Mx @ yt + rng.normal(size=4) * [0.5, 5, 20, 5],
                    rng.uniform([-4.0, -200.0], [8.0, 400.0])))
    return out


def installed_backends():
    return [s for s in ("osqp", "proxqp", "clarabel", "highs", "piqp") if s in qpsolvers.available_solvers]


OPTS = {"osqp": dict(eps_abs=1e-7, eps_rel=1e-7, max_iter=200000, polishing=True),
        "proxqp": dict(eps_abs=1e-10, eps_rel=0.0),
        "clarabel": dict(tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10),
        "highs": {}, "piqp": dict(eps_abs=1e-10, eps_rel=1e-10)}


@pytest.mark.filterwarnings("ignore::UserWarning", "ignore::PendingDeprecationWarning")
def test_qp_backends_agree(pssc_base):
    """daqp (direct) vs qpsolvers backends on the same QP, scenarios with active constraints.

    OSQP (ADMM) is not reliable on this QP: the Hessian has condition ~1e11 (the y~ direction is
    only regularised by reg = 1e-8) and OSQP hits its iteration limit on a few scenarios; when it
    does return a solution (polished) it agrees.  The others must solve all scenarios.
    """
    model, design, T, make = pssc_base
    backends = installed_backends()
    assert [b for b in backends if b != "osqp"], "need a qpsolvers backend besides daqp (proxqp/clarabel/...)"
    ref = make(solver="daqp")
    others = {b: make(solver=b, solver_options=OPTS[b]) for b in backends}
    worst = {b: 0.0 for b in backends}
    solved = {b: 0 for b in backends}
    n_active = 0
    sc = scenarios(model, design)
    for x, yd in sc:
        r0 = ref.solve(x, yd)
        assert r0.ok
        X0 = ref.predict(x, r0.U)
        at_bound = np.any(np.isclose(r0.U, pssc_base.u_lo - model.u0) | np.isclose(r0.U, pssc_base.u_hi - model.u0))
        off_sliding = np.max(np.abs(ref.xi_sequence(x, r0.U, r0.y_tilde))) > 1e-6
        term_active = np.max(T.F @ np.r_[X0[-1], r0.y_tilde] - T.f) > -1e-6
        n_active += int(at_bound or off_sliding or term_active)
        for b, P in others.items():
            r = P.solve(x, yd)
            if b != "osqp":
                assert r.ok, f"{b}: {r.message}"
            if not r.ok:
                continue
            solved[b] += 1
            X = P.predict(x, r.U)
            # state tolerance: predicted trajectories agree in their own units (CAD, K, kPa)
            err = np.max(np.abs(X - X0) / np.array([1.0, 10.0, 10.0, 10.0]))
            worst[b] = max(worst[b], err, np.max(np.abs(r.y_tilde - r0.y_tilde) / [1.0, 10.0]))
    print(f"\nbackend agreement vs daqp (scaled max abs diff): {worst}; solved {solved} of {len(sc)}; "
          f"scenarios with active constraints: {n_active}")
    assert n_active >= 3
    for b, e in worst.items():
        assert e < 1e-4, (b, e)
    if "osqp" in solved:
        assert solved["osqp"] >= len(sc) // 2


def test_socp_and_qp_agree_when_sliding_plan_feasible(pssc_base):
    """Both objectives are minimised by Xi = 0 when the DSMC trajectory to y~ is feasible."""
    model, design, T, make = pssc_base
    Pq, Ps = make(objective="qp"), make(objective="socp", solver="clarabel")
    for x, yd in near_steady_states(model, design, np.random.default_rng(7), 10):
        rq, rs = Pq.solve(x, yd), Ps.solve(x, yd)
        assert rq.ok and rs.ok
        np.testing.assert_allclose(Pq.predict(x, rq.U), Ps.predict(x, rs.U), atol=1e-5)


def test_bad_arguments(pssc_base):
    _, _, _, make = pssc_base
    with pytest.raises(ValueError, match="N must be an integer >= 1"):
        make(N=0)
    with pytest.raises(ValueError, match="objective"):
        make(objective="lp")
    with pytest.raises(ValueError, match="not installed"):
        make(solver="no_such_solver")
    with pytest.raises(ValueError, match="xi_weight"):
        PSSC(pssc_base[1], pssc_base[2], 5, pssc_base.u_lo, pssc_base.u_hi, pssc_base.y_lo, pssc_base.y_hi, xi_weight=[1.0, -1.0])


# -- the condensed problem, stated independently (fast unit checks; they also kill pssc.py's mutants) --
def simulate_rows(model, design, x, U, y_tilde, delta, u_prev, W, Wt, Wm):
    """[W xi(k+i); Wt e(k+i+1); Wm du(k+i)], i = 0..N-1, by simulating the model along the reference
    r(k+i) = y~ + delta(i) (delta(N) = 0), with xi(i) = s(i+1) + beta s(i), s = C x - r (Eq. 5, 18)."""
    N, m = U.shape
    r = [y_tilde + delta[i * m:(i + 1) * m] for i in range(N)] + [y_tilde]
    xs, prev, xi, e, du = np.asarray(x, float), u_prev, [], [], []
    for i in range(N):
        x1 = model.A @ xs + model.B @ U[i]
        xi.append(W * ((model.C @ x1 - r[i + 1]) + design.beta @ (model.C @ xs - r[i])))
        e.append(Wt * (model.C @ x1 - r[i + 1]))
        du.append(Wm * (U[i] - prev))
        xs, prev = x1, U[i]
    return np.concatenate(xi), np.concatenate(e), np.concatenate(du)


@pytest.mark.parametrize("objective,solver", [("qp", "daqp"), ("socp", "clarabel")])
@pytest.mark.parametrize("plus", [False, True], ids=["eq20", "pssc+"])
def test_objective_value_is_the_cost_of_the_returned_plan(pssc_base, objective, solver, plus):
    """The solver's objective at the returned (U, y~) is Eq. 20's cost of that plan computed by simulation
    (qp: squared norm; socp: the norm) + c'|y~ - y_d| + reg (|y~ - y_d|^2 + |t|^2), less the cost's
    constant (qp) - whether or not constraints bind; with preview and, for PSSC+, tracking and move rows."""
    model, design, T, make = pssc_base
    W, c = np.array(pssc_base.xi_weight), np.array(pssc_base.offset_weight)
    Wt, Wm = (np.array([1.0, 0.1]), np.array([0.05, 0.2])) if plus else (np.zeros(2), np.zeros(2))
    reg = 1e-3                                              # large enough to be seen in the objective
    P = make(N=4, objective=objective, solver=solver, reg=reg, track_weight=Wt if plus else None,
             move_weight=Wm if plus else None)
    assert P.n_cost_rows == 4 * 2 * (3 if plus else 1) and P.uses_last_input == plus
    rng = np.random.default_rng(3)
    for k, (x, yd) in enumerate(scenarios(model, design)[:8]):
        delta = np.zeros(8) if k % 2 else rng.normal(size=8) * np.tile([0.5, 20.0], 4)
        u_prev = rng.normal(size=2) * [2.0, 0.5]
        r = P.solve(x, yd, delta, u_prev)
        assert r.ok, r.message
        t = np.abs(r.y_tilde - yd)
        xi, e, du = simulate_rows(model, design, x, r.U, r.y_tilde, delta, u_prev if plus else np.zeros(2),
                                  W, Wt, Wm)
        rows = np.concatenate([xi, e, du])
        extra = c @ t + reg * (2 * t @ t) - reg * yd @ yd
        if objective == "qp":
            xi0, e0, du0 = simulate_rows(model, design, x, np.zeros((4, 2)), np.zeros(2), delta,
                                         u_prev if plus else np.zeros(2), W, Wt, Wm)
            expected = rows @ rows - np.concatenate([xi0, e0, du0]) @ np.concatenate([xi0, e0, du0]) + extra
        else:
            expected = np.linalg.norm(rows) + extra
        assert r.obj == pytest.approx(expected, rel=1e-6, abs=1e-6), (k, r.obj, expected)
        np.testing.assert_allclose(P.xi_sequence(x, r.U, r.y_tilde, delta).ravel(), xi / np.tile(W, 4),
                                   rtol=1e-9, atol=1e-9)
        assert r.U.shape == (4, 2) and np.array_equal(r.u, r.U[0]) and r.solve_time > 0
        assert r.solver_status == 1 and r.message == ""


def test_predictions_and_constraint_rows(pssc_base):
    """predict is the model's rollout; the general rows are C x(k+i) for i = 1..N-1 between the output
    bounds (a side that is infinite: no bound, both: no row), [x(k+N); y~] in T and -t <= y~ - y_d <= t."""
    from fmu_controller.pssc import INF
    model, design, T, make = pssc_base
    ylo, yhi = pssc_base.y_lo - model.y0, pssc_base.y_hi - model.y0
    ulo, uhi = pssc_base.u_lo - model.u0, pssc_base.u_hi - model.u0
    rng = np.random.default_rng(8)
    for N, lo, hi in ((3, ylo, yhi), (4, [-np.inf, ylo[1]], [yhi[0], np.inf]), (2, [-np.inf, ylo[1]], [np.inf, yhi[1]]),
                      (3, ylo, [np.inf, yhi[1]]), (3, [ylo[0], -np.inf], yhi)):
        P = PSSC(design, T, N, ulo, uhi, lo, hi)
        n_out = (N - 1) * int(np.sum(np.isfinite(lo) | np.isfinite(hi)))
        assert P.n_output_rows == n_out and P.n_terminal_rows == T.n_rows and P.n_rows == n_out + T.n_rows + 4
        assert P.nz == P.nU + 4 == 2 * N + 4 and P.nd == 2 * N           # nd: the preview vector's length
        x, yd = rng.normal(size=4) * [1.0, 10.0, 30.0, 10.0], rng.normal(size=2) * [1.0, 30.0]
        U, yt, t = rng.normal(size=(N, 2)), rng.normal(size=2), rng.normal(size=2)
        X = [x]
        for i in range(N):
            X.append(model.A @ X[-1] + model.B @ U[i])
        np.testing.assert_allclose(P.predict(x, U), np.array(X), rtol=1e-12, atol=1e-9)
        P.load_vectors(x, yd)
        z = np.r_[U.ravel(), yt, t]
        Az = P.Ag @ z
        _, bu_all, bl_all = P.qp_vectors
        bu, bl = bu_all[P.nU:], bl_all[P.nU:]
        np.testing.assert_array_equal(bu_all[:P.nU], np.tile(uhi, N))
        np.testing.assert_array_equal(bl_all[:P.nU], np.tile(ulo, N))
        j = 0
        for i in range(1, N):
            for o in range(2):
                if not (np.isfinite(lo[o]) or np.isfinite(hi[o])):
                    continue
                y = model.C[o] @ X[i]
                assert (Az[j] - bu[j] == pytest.approx(y - hi[o], abs=1e-9)) if np.isfinite(hi[o]) else bu[j] == INF
                assert (Az[j] - bl[j] == pytest.approx(y - lo[o], abs=1e-9)) if np.isfinite(lo[o]) else bl[j] == -INF
                j += 1
        np.testing.assert_allclose(Az[j:j + T.n_rows] - bu[j:j + T.n_rows], T.F @ np.r_[X[N], yt] - T.f,
                                   rtol=1e-9, atol=1e-9)
        assert np.all(bl[j:j + T.n_rows] == -INF)
        j += T.n_rows
        np.testing.assert_allclose(Az[j:j + 2] - bu[j:j + 2], yt - t - yd, atol=1e-12)
        np.testing.assert_allclose(Az[j + 2:j + 4] - bl[j + 2:j + 4], yt + t - yd, atol=1e-12)
        assert np.all(bl[j:j + 2] == -INF) and np.all(bu[j + 2:] == INF)


def test_constructor_validation(pssc_base):
    from fmu_controller.terminal_set import TerminalSet
    model, design, T, make = pssc_base
    for N in (0, -1, True, 2.0):
        with pytest.raises(ValueError, match=r"^N must be an integer >= 1, got %s$" % repr(N)):
            make(N=N)
    assert make(N=np.int64(2)).N == 2 and isinstance(make(N=np.int64(2)).N, int)
    with pytest.raises(ValueError, match=r"^objective must be 'qp' or 'socp', got 'lp'$"):
        make(objective="lp")
    for name in ("xi_weight", "offset_weight"):
        for bad in ([1.0, 0.0], [1.0, -1.0], [np.nan, 1.0], [np.inf, 1.0]):
            with pytest.raises(ValueError, match=r"^%s must be positive and finite, got \[" % name):
                PSSC(design, T, 2, pssc_base.u_lo, pssc_base.u_hi, pssc_base.y_lo, pssc_base.y_hi, **{name: bad})
    for name in ("track_weight", "move_weight"):
        for bad in ([-1e-3, 0.0], [np.inf, 0.0], [0.0, np.nan]):
            with pytest.raises(ValueError, match=r"^%s must be finite and >= 0, got \[" % name):
                make(N=2, **{name: bad})
        P = make(N=2, **{name: [0.0, 0.0]})                   # 0: no rows
        assert P.n_cost_rows == 4 and not P.uses_last_input
    for bad in (-1e-9, np.nan, np.inf):
        with pytest.raises(ValueError, match=r"^reg must be finite and >= 0, got "):
            make(N=2, reg=bad)
    assert make(N=2, objective="socp", solver="clarabel", reg=0.0).reg == 0.0
    with pytest.raises(ValueError, match=r"^terminal set has dimension 5, expected n \+ m = 6$"):
        PSSC(design, TerminalSet(F=np.eye(5), f=np.ones(5)), 2, pssc_base.u_lo, pssc_base.u_hi, pssc_base.y_lo, pssc_base.y_hi)
    with pytest.raises(ValueError, match=r"^objective 'socp' is solved with Clarabel only, got solver='proxqp'$"):
        make(objective="socp", solver="proxqp")
    with pytest.raises(ValueError, match=r"^solver 'no_such_solver' is not installed; available qpsolvers "
                                         r"backends: \[.*'proxqp'"):
        make(solver="No_Such_Solver")
    # defaults: unit weights, no PSSC+ rows; the solver name is case-insensitive
    P = PSSC(design, T, 2, pssc_base.u_lo, pssc_base.u_hi, pssc_base.y_lo, pssc_base.y_hi, solver="DAQP")
    assert P.solver == "daqp" and P.objective == "qp" and P.reg == 1e-8
    for v in (P.xi_weight, P.offset_weight):
        np.testing.assert_array_equal(v, [1.0, 1.0])
    for v in (P.track_weight, P.move_weight):
        np.testing.assert_array_equal(v, [0.0, 0.0])
    np.testing.assert_array_equal(P.u_lo, pssc_base.u_lo)
    np.testing.assert_array_equal(P.y_hi, pssc_base.y_hi)


def test_bounds_and_weights_as_columns_are_read_as_vectors(pssc_base):
    """Bounds and weights are any array-like of m numbers (columns, nested lists): the same QP."""
    model, design, T, _ = pssc_base
    ulo, uhi, ylo, yhi = pssc_base.u_lo - model.u0, pssc_base.u_hi - model.u0, pssc_base.y_lo - model.y0, pssc_base.y_hi - model.y0
    weights = dict(xi_weight=pssc_base.xi_weight, offset_weight=pssc_base.offset_weight, track_weight=[0.5, 0.01], move_weight=[0.1, 0.2])
    flat = PSSC(design, T, 3, ulo, uhi, ylo, yhi, **weights)
    col = PSSC(design, T, 3, ulo[:, None], uhi[:, None].tolist(), ylo.reshape(2, 1), [[yhi[0]], [yhi[1]]],
               **{k: np.reshape(v, (2, 1)) for k, v in weights.items()})
    for name in ("u_lo", "u_hi", "y_lo", "y_hi", "xi_weight", "offset_weight", "track_weight", "move_weight"):
        assert getattr(col, name).shape == (2,), name
        np.testing.assert_array_equal(getattr(col, name), getattr(flat, name))
    np.testing.assert_array_equal(col.Rz, flat.Rz)
    rng = np.random.default_rng(4)
    for x_, yd_ in ((np.zeros(4), np.zeros(2)), (rng.normal(size=4), rng.normal(size=2)), (rng.normal(size=4), rng.normal(size=2))):
        col.load_vectors(x_, yd_)
        flat.load_vectors(x_, yd_)
        np.testing.assert_array_equal(np.concatenate(col.qp_vectors), np.concatenate(flat.qp_vectors))
    x, yd = design.Mx @ np.array([1.0, 20.0]), np.array([2.0, 60.0])
    for P in (flat, col):
        P.add_last_input(np.array([1.0, -0.5]))
    np.testing.assert_array_equal(col.solve(x, yd).U, flat.solve(x, yd).U)


def test_the_osqp_defaults_use_the_installed_osqps_own_setting_names(pssc_base):
    """Polishing is named as the installed OSQP names it (``polishing`` from 1.0, ``polish`` before): set up
    with the PSSC's defaults, OSQP warns of no deprecated or unknown setting."""
    import warnings

    import scipy.sparse as sp
    osqp = pytest.importorskip("osqp")
    model, design, T, make = pssc_base
    options = make(solver="osqp").solver_options
    solver = osqp.OSQP()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        solver.setup(P=sp.csc_matrix(np.eye(2)), q=np.ones(2), A=sp.csc_matrix(np.eye(2)), l=-np.ones(2),
                     u=np.ones(2), verbose=False, **options)


def test_backend_defaults_and_options(pssc_base):
    """Iterative backends get tolerances that make them reliable here, which user options override;
    options reach DAQP (an iteration limit of 1 fails a solve whose constraints bind)."""
    model, design, T, make = pssc_base
    assert make(solver="proxqp").solver_options == {"eps_abs": 1e-9}
    assert make(solver="proxqp", solver_options={"eps_abs": 1e-6}).solver_options == {"eps_abs": 1e-6}
    osqp = make(solver="osqp").solver_options
    assert osqp["eps_abs"] == 1e-7 and osqp["eps_rel"] == 1e-7 and osqp["max_iter"] == 20000
    assert osqp.get("polishing", osqp.get("polish")) is True
    assert make(solver="clarabel").solver_options == {}
    P, failed = make(solver_options={"iter_limit": 1}), 0
    assert P.solver_options == {"iter_limit": 1}
    for x, yd in scenarios(model, design)[:6]:
        r = P.solve(x, yd)
        if not r.ok:
            assert r.message == "DAQP: iteration limit reached" and r.solver_status == -4
            assert r.u is None and r.U is None and r.y_tilde is None and np.isnan(r.obj)
            failed += 1
    assert failed >= 3


@pytest.mark.parametrize("objective,solver", [("qp", "daqp"), ("qp", "proxqp"), ("socp", "clarabel")])
def test_infeasible_state_is_reported(pssc_base, objective, solver):
    """A state no input can bring into T in N steps: not ok, a message naming the solver's verdict."""
    model, design, T, make = pssc_base
    P = make(N=2, objective=objective, solver=solver)
    r = P.solve(np.array([0.0, 50000.0, 0.0, 0.0]), np.zeros(2))      # T_soc 50,000 K off
    assert not r.ok and r.u is None
    assert {"daqp": "DAQP: infeasible", "proxqp": "proxqp: no solution found",
            "clarabel": "clarabel: PrimalInfeasible"}[solver] == r.message
    r = P.solve(np.zeros(4), np.zeros(2))                      # and it recovers
    assert r.ok and np.allclose(r.u, 0.0, atol=1e-6)


@pytest.mark.parametrize("objective,solver", [("qp", "daqp"), ("qp", "clarabel"), ("socp", "clarabel")])
def test_state_round_trip_restores_exactly(pssc_base, objective, solver):
    model, design, T, make = pssc_base
    P = make(N=3, objective=objective, solver=solver)
    assert P.get_state() == {"z_prev": None, "cl_update_ok": True}
    sc = scenarios(model, design)
    P.solve(*sc[0])
    st = P.get_state()
    assert len(st["z_prev"]) == P.nz and st["cl_update_ok"] is True
    np.testing.assert_array_equal(P.check_state(st), st["z_prev"])
    assert P.check_state({"z_prev": None, "cl_update_ok": 1}) is None
    Q = make(N=3, objective=objective, solver=solver)
    Q.set_state(st)
    np.testing.assert_array_equal(Q.last_solution, st["z_prev"])
    for x, yd in sc[1:5]:
        a, b = P.solve(x, yd), Q.solve(x, yd)
        np.testing.assert_array_equal(a.U, b.U)
        np.testing.assert_array_equal(a.y_tilde, b.y_tilde)
    with pytest.raises(ValueError, match=r"^PSSC warm start has \(3,\) values, expected \(10,\)$"):
        Q.set_state({"z_prev": [0.0, 1.0, 2.0], "cl_update_ok": True})
    with pytest.raises(KeyError):
        Q.set_state({"z_prev": None})
    if objective == "socp":                                    # Clarabel rebuilt instead of updated
        Q.set_state({**st, "cl_update_ok": False})
        assert Q.get_state()["cl_update_ok"] is False
        x, yd = sc[6]
        a, b = P.solve(x, yd), Q.solve(x, yd)
        np.testing.assert_allclose(a.U, b.U, atol=1e-7)


def test_solver_failures_are_results_not_exceptions(pssc_base, monkeypatch):
    """A backend that raises, finds nothing, or returns non-finite values gives ok = False with a message
    (the controller then falls back); Clarabel that cannot update is rebuilt, with the same solution."""
    from types import SimpleNamespace
    model, design, T, make = pssc_base
    x, yd = scenarios(model, design)[2]
    P = make(N=3, solver="proxqp")
    ref = P.solve(x, yd)
    assert ref.ok and ref.solver_status == 1

    def boom(*a, **k):
        raise RuntimeError("boom")
    monkeypatch.setattr(qpsolvers, "solve_problem", boom)
    r = P.solve(x, yd)
    assert not r.ok and r.message == "proxqp raised RuntimeError: boom" and r.solver_status == -1
    for sol, msg in ((SimpleNamespace(found=False, x=None, obj=None), "proxqp: no solution found"),
                     (SimpleNamespace(found=True, x=None, obj=None), "proxqp: no solution found"),
                     (SimpleNamespace(found=True, x=np.full(P.nz, np.nan), obj=0.0),
                      "solver returned non-finite values")):
        monkeypatch.setattr(qpsolvers, "solve_problem", lambda *a, _s=sol, **k: _s)
        r = P.solve(x, yd)
        assert not r.ok and r.message == msg and r.u is None
    z = ref.U.ravel().tolist() + [0.0] * 4
    for obj in (None, 2.5):
        monkeypatch.setattr(qpsolvers, "solve_problem", lambda *a, _o=obj, **k: SimpleNamespace(found=True, x=z, obj=_o))
        r = P.solve(x, yd)
        assert r.ok and r.U.dtype == float and (np.isnan(r.obj) if obj is None else r.obj == 2.5)
    np.testing.assert_array_equal(P.get_state()["z_prev"], z)
    monkeypatch.undo()
    # the previous solution is passed as the initial values (warm start of the backends)
    seen = []
    real = qpsolvers.solve_problem
    monkeypatch.setattr(qpsolvers, "solve_problem", lambda *a, **k: seen.append(k["initvals"]) or real(*a, **k))
    P.solve(x, yd)
    P.solve(x, yd)
    assert seen[0] is not None and seen[1] is not None
    np.testing.assert_allclose(seen[1][:P.nU], ref.U.ravel(), atol=1e-6)
    monkeypatch.undo()
    # Clarabel without a working update: rebuilt every solve, same answer
    a = make(N=3, objective="socp", solver="clarabel").solve(x, yd)

    def no_update(**kw):
        raise AttributeError("no update")
    built = clarabel_solvers(monkeypatch, update=no_update)
    S = make(N=3, objective="socp", solver="clarabel")
    b = S.solve(x, yd)
    assert b.ok and S.get_state()["cl_update_ok"] is False and len(built) == 2
    np.testing.assert_allclose(b.U, a.U, atol=1e-7)
    c = S.solve(*scenarios(model, design)[3])
    assert c.ok and len(built) == 3


def test_vectors_are_affine_in_the_parameters_and_bindable(pssc_base):
    """The per-cycle vectors are one affine map of p = [x; y_d] (+ the preview and u(k-1) parts, linear,
    in f only); a zero preview leaves them bit for bit; bind_vectors moves them into the caller's buffer."""
    model, design, T, make = pssc_base
    P = make(N=3, track_weight=[1.0, 0.1], move_weight=[0.1, 0.1])
    rng = np.random.default_rng(2)
    x, yd = rng.normal(size=4), rng.normal(size=2)

    def vectors(x, yd, delta=None, u_prev=None):
        P.load_vectors(x, yd, delta)
        if u_prev is not None:
            P.add_last_input(u_prev)
        return np.concatenate(P.qp_vectors)
    v0 = vectors(x, yd)
    np.testing.assert_array_equal(vectors(x, yd, np.zeros(6)), v0)
    nf = P.qp_vectors[0].size
    d1, d2 = rng.normal(size=6), rng.normal(size=6)
    step1, step2 = vectors(x, yd, d1) - v0, vectors(x, yd, d2) - v0
    assert np.any(step1[:nf] != 0) and np.all(step1[nf:] == 0)
    np.testing.assert_allclose(vectors(x, yd, d1 + d2) - v0, step1 + step2, atol=1e-12)
    u1, u2 = rng.normal(size=2), rng.normal(size=2)
    move1, move2 = vectors(x, yd, u_prev=u1) - v0, vectors(x, yd, u_prev=u2) - v0
    assert np.any(move1[:nf] != 0) and np.all(move1[nf:] == 0)
    np.testing.assert_allclose(vectors(x, yd, u_prev=u1 + u2) - v0, move1 + move2, atol=1e-12)
    c = vectors(np.zeros(4), np.zeros(2))                                # the affine map's constant
    size = v0.size
    buf = np.full(size + 3, 7.0)                             # the QP's vectors are f, bupper, blower only
    view = buf[1:-2]
    vectors(x, yd)
    P.bind_vectors(view)
    np.testing.assert_array_equal(view, v0)
    assert buf[0] == 7.0 and np.all(buf[-2:] == 7.0)
    P.load_vectors(2 * x, 2 * yd)
    np.testing.assert_allclose(view, 2 * v0 - c, rtol=1e-12, atol=1e-9)   # affine: M (2p) + c
    r1 = P.solve(x, yd)
    r2 = make(N=3, track_weight=[1.0, 0.1], move_weight=[0.1, 0.1]).solve(x, yd)
    np.testing.assert_array_equal(r1.U, r2.U)


def test_admissible_target_without_a_polygon_leaves_the_target(pssc_base, monkeypatch):
    """No polygon of admissible steady outputs (qhull fails, or m != 2): the target (each of
    ``admissible_points``' too) is left as it is;
    an admissible target is returned exactly, an inadmissible one moved onto the polygon's boundary."""
    import scipy.spatial
    model, design, T, make = pssc_base
    P = make(N=2)
    inside, outside = np.array([0.5, 10.0]), np.array([0.0, 900.0])
    np.testing.assert_array_equal(P.admissible_target(inside), inside)
    y = P.admissible_target(outside)
    F, f = P.admissible_set
    assert np.all(F @ y <= f + 1e-7) and np.max(F @ y - f) > -1e-7 and y[1] < outside[1]
    assert y[0] == pytest.approx(outside[0])                    # L1 with c = (1, 0.1): IMEP moves, CA50 not
    Q = make(N=2)

    def fail(*a, **k):
        raise RuntimeError("qhull")
    monkeypatch.setattr(scipy.spatial, "HalfspaceIntersection", fail)
    np.testing.assert_array_equal(Q.admissible_target(outside), outside)
    assert Q.admissible_points([0.0, 900.0, 0.5, 10.0]) == [0.0, 900.0, 0.5, 10.0]    # the flat form too
    assert Q.admissible_polygon is None
    # a single-input single-output design: no polygon, targets left
    A, B, C = np.diag([0.5, 0.3]), np.array([[1.0], [0.5]]), np.array([[1.0, 0.0]])
    d1 = SlidingDesign(A, B, C, [-0.5])
    T1 = tracking_invariant_set(d1, *box_rows([-1.0], [1.0], C), *box_rows([-2.0], [2.0]))
    P1 = PSSC(d1, T1, 2, [-2.0], [2.0], [-1.0], [1.0])
    np.testing.assert_array_equal(P1.admissible_target([5.0]), [5.0])
    assert P1.admissible_points([5.0, -3.0]) == [5.0, -3.0]
    assert P1.admissible_polygon is None and P1.solve([0.0, 0.0], [0.5]).ok


def test_cold_start_failure_is_an_error(pssc_base, monkeypatch):
    model, design, T, make = pssc_base
    daqp_models(monkeypatch, update=lambda **kw: -3)
    P = make(N=2)
    with pytest.raises(RuntimeError, match=r"^DAQP update \(cold start\) failed \(exitflag -3\)$"):
        P.get_state()


def test_socp_is_quiet_and_takes_its_options(pssc_base, capfd):
    """Clarabel prints nothing (the FMU's stdout stays clean) and receives solver_options: an iteration
    cap of 1 makes a binding solve fail with Clarabel's verdict."""
    model, design, T, make = pssc_base
    sc = scenarios(model, design)
    P = make(N=3, objective="socp", solver="clarabel")
    assert P.solve(*sc[0]).ok
    out, err = capfd.readouterr()
    assert out == "" and err == ""
    Q = make(N=3, objective="socp", solver="clarabel", solver_options={"max_iter": 1})
    r = Q.solve(*sc[0])
    assert not r.ok and r.message == "clarabel: MaxIterations" and r.solver_status == -1


def test_check_state_reads_floats(pssc_base):
    model, design, T, make = pssc_base
    P = make(N=2)
    z = P.check_state({"z_prev": [0] * P.nz, "cl_update_ok": True})
    assert z.dtype == np.float64 and z.shape == (P.nz,)


def test_clarabel_almost_solved_is_used_with_status_2(pssc_base, monkeypatch):
    """Clarabel's AlmostSolved (reduced accuracy) is a usable solution: ok, status 2, a message saying so."""
    import clarabel
    from types import SimpleNamespace
    model, design, T, make = pssc_base
    x, yd = scenarios(model, design)[2]
    P = make(N=3, objective="socp", solver="clarabel")
    ref = P.solve(x, yd)
    assert ref.ok and ref.solver_status == 1 and ref.message == ""

    def almost(inner):
        s = inner.solve()
        return SimpleNamespace(status=clarabel.SolverStatus.AlmostSolved, x=s.x, obj_val=s.obj_val)
    clarabel_solvers(monkeypatch, solve=almost)
    r = make(N=3, objective="socp", solver="clarabel").solve(x, yd)
    assert r.ok and r.solver_status == 2 and r.message == "clarabel: almost solved"
    np.testing.assert_allclose(r.U, ref.U, atol=1e-9)
    assert r.obj == pytest.approx(ref.obj)


def test_results_of_the_qpsolvers_path(pssc_base, monkeypatch):
    """proxqp where lower input bounds bind agrees with DAQP (the bounds reach the backend); success has
    an empty message, a failure ok = False, status 0 and a measured solve time; OSQP gets its polishing
    switch under the name the installed OSQP reads (no deprecation warning)."""
    import time
    import warnings
    from types import SimpleNamespace
    model, design, T, make = pssc_base
    ulo = np.array([-2.0, -1.0])                            # narrower lower input bounds: they bind
    uhi = pssc_base.u_hi - model.u0
    kw = dict(xi_weight=pssc_base.xi_weight, offset_weight=pssc_base.offset_weight)
    D = PSSC(design, T, 3, ulo, uhi, pssc_base.y_lo - model.y0, pssc_base.y_hi - model.y0, **kw)
    Q = PSSC(design, T, 3, ulo, uhi, pssc_base.y_lo - model.y0, pssc_base.y_hi - model.y0, solver="proxqp", **kw)
    lows = 0
    for x, yd in scenarios(model, design):
        a = D.solve(x, yd)
        t0 = time.perf_counter()
        b = Q.solve(x, yd)
        wall = time.perf_counter() - t0
        assert a.ok and b.ok and b.message == "" and 0.0 < b.solve_time <= wall
        lows += int(np.any(np.isclose(a.U, ulo, atol=1e-7)))
        np.testing.assert_allclose(b.U, a.U, atol=1e-6)
    assert lows >= 3
    monkeypatch.setattr(qpsolvers, "solve_problem", lambda *a, **k: SimpleNamespace(found=False, x=None, obj=None))
    t0 = time.perf_counter()
    r = Q.solve(*scenarios(model, design)[0])
    wall = time.perf_counter() - t0
    assert r.ok is False and r.solver_status == 0 and isinstance(r.solve_time, float) and 0.0 < r.solve_time <= wall
    monkeypatch.undo()
    O = make(N=3, solver="osqp")
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        O.solve(*scenarios(model, design)[2])
    assert not [w for w in seen if "deprecated" in str(w.message)]
    y = D.admissible_target([0, 10])                       # integer targets come back as floats
    assert y.dtype == np.float64


def _closest_admissible_one_by_one(P, y):
    """The weighted-L1 projection of one target as a loop over candidate lists (the batch's oracle)."""
    F, f = P.admissible_set
    if np.all(F @ y <= f + 1e-9):
        return y
    V, (W, invW) = P.admissible_polygon.vertices, P.admissible_polygon.edges
    cands = [V]
    for ax in range(2):
        s = (y[ax] - V[:, ax]) * invW[:, ax]
        ok = (s >= 0.0) & (s <= 1.0)
        cands.append(V[ok] + s[ok, None] * W[ok])
    C = np.vstack(cands)
    return C[int(np.argmin(np.abs(C - y) @ P.offset_weight))]


def test_admissible_targets_in_one_batch_equal_each_target_projected_alone(pssc_base):
    """Rows inside, outside in every direction, on the lines through the vertices, repeated: the
    batch gives, bit for bit, each row's own projection."""
    model, design, T, make = pssc_base
    P = make(N=3)
    P.admissible_target(np.zeros(2))
    rng = np.random.default_rng(5)
    V = P.admissible_polygon.vertices
    Y = np.vstack([rng.normal(0.0, [3.0, 300.0], (400, 2)), V * 1.5, V + [0.0, 50.0], [[0.0, 0.0]] * 3,
                   np.repeat(V[:1] * 2.0, 3, axis=0)])
    expected = np.array([_closest_admissible_one_by_one(P, y) for y in Y])
    assert np.array_equal(P.admissible_targets(Y), expected)
    assert np.array_equal(P.admissible_target(Y[7]), expected[7])
    assert (expected != Y).any(axis=1).sum() > 100     # many rows outside were moved


def test_admissible_target_on_the_boundary_is_itself(pssc_base):
    """A target on the edge of the admissible polygon (within 1e-9) is admissible: returned as it is."""
    model, design, T, make = pssc_base
    P = make(N=2)
    P.admissible_target(np.zeros(2))
    V = P.admissible_polygon.vertices
    for i in range(len(V)):
        mid = 0.5 * (V[i] + V[(i + 1) % len(V)])
        y = P.admissible_target(mid)
        assert np.array_equal(y, mid), (i, y - mid)


@pytest.mark.parametrize("ylo, yhi, ulo, uhi, targets", [
    # a box wholly at negative output deviations (inradius 0.25)
    ([-1.6, -1.6], [-1.1, -1.0], [-20.0, -9.0], [20.0, 6.0], [[5.0, 5.0], [-1.3, 40.0], [-9.0, -1.3]]),
    # a parallelogram cut by the inputs' box (steady u = Mu y), at negative input deviations (inradius
    # 0.18): seen from a point outside it in a corner region, its vertices are not in angular order
    ([-8.0, -200.0], [8.0, 200.0], [-4.0, -2.0], [-2.0, -1.0],
     [[0.0, 0.0], [5.0, 300.0], [-5.0, -300.0], [0.5, -150.0], [0.5, -72.0]]),
])
def test_admissible_polygon_of_a_small_offset_set(pssc_base, ylo, yhi, ulo, uhi, targets):
    """The admissible polygon Y is found and ordered for any non-empty set, also a small one (inradius
    below 1) that lies wholly at negative deviations from the operating point: its vertices
    satisfy F y <= f with two rows active, run counter-clockwise, and the projection of a target
    outside it is the c-weighted L1 closest point (an independent LP)."""
    from scipy.optimize import linprog

    model, design, _, _ = pssc_base
    ylo, yhi, ulo, uhi = (np.array(v) for v in (ylo, yhi, ulo, uhi))
    T = tracking_invariant_set(design, *box_rows(ylo, yhi, model.C), *box_rows(ulo, uhi), lam=0.99)
    P = PSSC(design, T, 3, ulo, uhi, ylo, yhi, xi_weight=pssc_base.xi_weight, offset_weight=pssc_base.offset_weight)
    for y_d in targets:
        y = P.admissible_target(np.array(y_d))
        F, f = P.admissible_set
        c = np.asarray(pssc_base.offset_weight)
        # min c't s.t. -t <= y - y_d <= t, F y <= f  over (y, t)
        A = np.block([[np.eye(2), -np.eye(2)], [-np.eye(2), -np.eye(2)], [F, np.zeros_like(F)]])
        b = np.r_[y_d, -np.asarray(y_d), f]
        ref = linprog(np.r_[0.0, 0.0, c], A_ub=A, b_ub=b, bounds=[(None, None)] * 4, method="highs")
        assert ref.status == 0
        assert np.abs(y - y_d) @ c == pytest.approx(ref.fun, abs=1e-9), y_d
        assert np.all(F @ y <= f + 1e-9)
    V = P.admissible_polygon.vertices
    F, f = P.admissible_set
    assert V is not None and len(V) == 4
    for v in V:
        assert np.all(F @ v <= f + 1e-9) and np.sum(np.abs(F @ v - f) <= 1e-9) >= 2
    E = np.roll(V, -1, axis=0) - V
    assert np.all(E[:, 0] * np.roll(E, -1, axis=0)[:, 1] - E[:, 1] * np.roll(E, -1, axis=0)[:, 0] > 0)


def test_daqp_exit_flags(pssc_base, monkeypatch):
    """Only a positive DAQP exit flag (1 optimal, 2 soft optimal) is a solution; the others are failures
    with DAQP's meaning, or the flag itself when DAQP documents none (0 among them)."""
    model, design, T, make = pssc_base
    x, yd = scenarios(model, design)[2]
    assert make(N=3).solve(x, yd).solver_status == 1
    flag = [1]
    daqp_models(monkeypatch, solve=lambda inner: (*inner.solve()[:2], flag[0], {}))
    P = make(N=3)
    for flag[0], msg in ((0, "DAQP exitflag 0"), (-9, "DAQP exitflag -9"), (-4, "DAQP: iteration limit reached"),
                         (-1, "DAQP: infeasible")):
        r = P.solve(x, yd)
        assert not r.ok and r.solver_status == flag[0] and r.message == msg and r.u is None
    flag[0] = 2
    r = P.solve(x, yd)
    assert r.ok and r.solver_status == 2


def test_a_polygon_of_inradius_up_to_1e_9_is_no_polygon(pssc_base):
    """Y = {|y1| <= 1, 0 <= y2 <= h}: up to inradius h/2 = 1e-9 the polygon is taken as flat (no
    vertices, targets left as they are, as for an empty set); above, targets are projected onto it."""
    from fmu_controller.terminal_set import TerminalSet
    _, design, _, _ = pssc_base
    F = np.zeros((4, 6))
    F[0, 4], F[1, 4], F[2, 5], F[3, 5] = 1.0, -1.0, 1.0, -1.0
    for h, flat in ((1e-9, True), (2e-9, True), (4e-9, False)):
        P = PSSC(design, TerminalSet(F=F, f=np.array([1.0, 1.0, h, 0.0])), 2, [-20, -9], [20, 6],
                 [-5, -100], [5, 100])
        y = P.admissible_target(np.array([3.0, 1.0]))
        assert (P.admissible_polygon is None) is flat, h
        np.testing.assert_array_equal(y, [3.0, 1.0] if flat else [1.0, h])


def test_socp_with_the_default_solver_is_clarabel(pssc_base):
    """objective = "socp" without a solver (default "daqp", any case) is solved with Clarabel."""
    model, design, T, _ = pssc_base
    ulo, uhi, ylo, yhi = pssc_base.u_lo - model.u0, pssc_base.u_hi - model.u0, pssc_base.y_lo - model.y0, pssc_base.y_hi - model.y0
    x, yd = scenarios(model, design)[2]
    ref = PSSC(design, T, 3, ulo, uhi, ylo, yhi, objective="socp", solver="clarabel").solve(x, yd)
    for kw in ({}, {"solver": "DAQP"}):
        r = PSSC(design, T, 3, ulo, uhi, ylo, yhi, objective="socp", **kw).solve(x, yd)
        assert r.ok
        np.testing.assert_array_equal(r.U, ref.U)


def test_qpsolvers_matrices_are_converted_once_for_sparse_only_backends(pssc_base, monkeypatch):
    """A backend that takes only sparse matrices (OSQP, Clarabel) gets CSC matrices built once; one that
    takes dense ones (proxqp) gets the dense arrays."""
    import scipy.sparse as sp
    _, _, _, make = pssc_base
    real, problems = qpsolvers.solve_problem, []
    monkeypatch.setattr(qpsolvers, "solve_problem", lambda problem, **k: problems.append(problem) or real(problem, **k))
    for solver, sparse in (("osqp", True), ("clarabel", True), ("proxqp", False)):
        if solver not in qpsolvers.available_solvers:
            continue
        P = make(N=3, solver=solver)
        problems.clear()
        for _ in range(2):
            P.solve(np.zeros(4), np.zeros(2))                 # at the operating point
        first, second = problems
        assert sp.issparse(first.G) is sparse and sp.issparse(first.P) is sparse, solver
        assert second.G is first.G and second.P is first.P, solver


def test_daqp_setup_failure_is_an_error(pssc_base, monkeypatch):
    import daqp
    _, _, _, make = pssc_base

    class Failing:
        def setup(self, *a):
            return -5, 0.0
    monkeypatch.setattr(daqp, "Model", Failing)
    with pytest.raises(RuntimeError, match=r"^DAQP setup failed \(exitflag -5\)$"):
        make(N=3)


def test_last_input_as_floats_is_the_product_bit_for_bit(pssc_base):
    """``add_last_input`` adds ``last_input_map @ u(k-1)`` to f (``qp_vectors``) entry by entry: the same bits as
    the product for the move cost's map (one coefficient per row), and zero where no move is weighted."""
    model, design, T, make = pssc_base
    P = make(N=3, track_weight=[1.0, 0.1], move_weight=[0.1, 0.3])
    Mu = P.last_input_map
    assert np.count_nonzero(Mu) == 2 and max(np.count_nonzero(Mu, axis=1)) == 1
    rng = np.random.default_rng(8)
    for u in [rng.normal(size=2) * 10 ** rng.uniform(-3, 3) for _ in range(50)] + [np.zeros(2), np.array([-0.0, 1.0])]:
        x, yd = rng.normal(size=4), rng.normal(size=2)
        P.load_vectors(x, yd)
        expected = P.qp_vectors[0] + Mu @ u
        P.add_last_input(u)
        np.testing.assert_array_equal(P.qp_vectors[0], expected)
    unweighted = make(N=3, track_weight=[1.0, 0.1], move_weight=[0.0, 0.3])
    assert np.count_nonzero(unweighted.last_input_map[:, 0]) == 0 and np.count_nonzero(unweighted.last_input_map) == 1
