"""PSSC (Eq. 20): N = 1 equals the DSMC, QP/SOCP and solver backends agree."""
import numpy as np
import pytest
import qpsolvers

from fmu_controller.linear_model import synthetic_rcci_model
from fmu_controller.pssc import PSSC
from fmu_controller.sliding import SlidingDesign
from fmu_controller.terminal_set import box_rows, tracking_invariant_set

Y_LO, Y_HI = np.array([-5.0, 100.0]), np.array([25.0, 1200.0])
U_LO, U_HI = np.array([20.0, 15.0]), np.array([60.0, 24.0])
W_XI, W_OFF = [1.0, 0.1], [1.0, 0.1]


@pytest.fixture(scope="module")
def base():
    model = synthetic_rcci_model()
    design = SlidingDesign(model.A, model.B, model.C, [-0.5, -0.5])
    ylo, yhi = Y_LO - model.y0, Y_HI - model.y0
    ulo, uhi = U_LO - model.u0, U_HI - model.u0
    Fx, fx = box_rows(ylo, yhi, model.C)
    Fu, fu = box_rows(ulo, uhi)
    T = tracking_invariant_set(design, Fx, fx, Fu, fu, lam=0.99)

    def make(N=5, objective="qp", solver="daqp", **kw):
        return PSSC(design, T, N, ulo, uhi, ylo, yhi, objective=objective, solver=solver,
                    xi_weight=W_XI, offset_weight=W_OFF, **kw)
    return model, design, T, make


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
def test_N1_inactive_constraints_equals_dsmc(base, objective, solver):
    model, design, T, make = base
    P = make(N=1, objective=objective, solver=solver)
    rng = np.random.default_rng(0)
    for x, yd in near_steady_states(model, design, rng, 25):
        r = P.solve(x, yd)
        assert r.ok, r.message
        u_dsmc = design.u_eq(x, yd, yd)                       # Eq. 7, H(k) = H(k+1) = y_d
        # constraints must be inactive for the comparison to apply
        x1 = model.A @ x + model.B @ u_dsmc
        assert T.contains(np.r_[x1, yd], tol=-1e-6)
        assert np.all(u_dsmc > U_LO - model.u0) and np.all(u_dsmc < U_HI - model.u0)
        np.testing.assert_allclose(r.u, u_dsmc, atol=1e-6, rtol=0)
        np.testing.assert_allclose(r.y_tilde, yd, atol=1e-6)
        np.testing.assert_allclose(P.xi_sequence(x, r.U, r.y_tilde), 0.0, atol=1e-6)


def test_paper_indexing_is_ill_posed_for_N1(base):
    """With the paper's Xi(k+1) (closed by the terminal law) the N = 1 cost has no u(k) term:
    every u(k) keeping [x(k+1); y~] in T is optimal, so 'PSSC = DSMC' cannot follow from it."""
    model, design, T, make = base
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
def test_qp_backends_agree(base):
    """daqp (direct) vs qpsolvers backends on the same QP, scenarios with active constraints.

    OSQP (ADMM) is not reliable on this QP: the Hessian has condition ~1e11 (the y~ direction is
    only regularised by reg = 1e-8) and OSQP hits its iteration limit on a few scenarios; when it
    does return a solution (polished) it agrees.  The others must solve all scenarios.
    """
    model, design, T, make = base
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
        at_bound = np.any(np.isclose(r0.U, U_LO - model.u0) | np.isclose(r0.U, U_HI - model.u0))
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


def test_socp_and_qp_agree_when_sliding_plan_feasible(base):
    """Both objectives are minimised by Xi = 0 when the DSMC trajectory to y~ is feasible."""
    model, design, T, make = base
    Pq, Ps = make(objective="qp"), make(objective="socp", solver="clarabel")
    for x, yd in near_steady_states(model, design, np.random.default_rng(7), 10):
        rq, rs = Pq.solve(x, yd), Ps.solve(x, yd)
        assert rq.ok and rs.ok
        np.testing.assert_allclose(Pq.predict(x, rq.U), Ps.predict(x, rs.U), atol=1e-5)


def test_bad_arguments(base):
    _, _, _, make = base
    with pytest.raises(ValueError, match="N must be an integer >= 1"):
        make(N=0)
    with pytest.raises(ValueError, match="objective"):
        make(objective="lp")
    with pytest.raises(ValueError, match="not installed"):
        make(solver="no_such_solver")
    with pytest.raises(ValueError, match="xi_weight"):
        PSSC(base[1], base[2], 5, U_LO, U_HI, Y_LO, Y_HI, xi_weight=[1.0, -1.0])
