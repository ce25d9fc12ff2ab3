"""Preview targets: Eq. 7 as printed, the PSSC with preview = the DSMC with preview where
nothing binds, constant targets unchanged bit for bit, recursive feasibility under random steps, and
Eq. 20 as printed (objective socp, unit weights) against an independent Clarabel formulation."""
import numpy as np
import pytest
import scipy.sparse as sp

from fmu_controller.controller import ControllerSettings, CycleController, Status
from fmu_controller.dsmc import DSMC
from fmu_controller.pssc import PSSC
from fmu_controller.psscplus_fmu import PSSC_PLUS


def dsmc_rollout(model, design, x, traj):
    """The DSMC with preview (Eq. 7, H(i) = traj[i], H(i+1) = traj[i+1]) along the horizon."""
    U = []
    for i in range(len(traj) - 1):
        u = design.u_eq(x, traj[i], traj[i + 1])
        U.append(u)
        x = model.A @ x + model.B @ u
    return np.array(U), x


@pytest.mark.parametrize("N", [1, 3, 5])
@pytest.mark.parametrize("objective,solver", [("qp", "daqp"), ("socp", "clarabel")])
def test_pssc_with_preview_is_the_dsmc_with_preview_where_nothing_binds(pssc_base, N, objective, solver):
    """Xi = 0 along previewed admissible targets has cost 0 with y~ = y_d(k+N): the optimum's plan is
    the DSMC trajectory, its first move Eq. 7 with H(k), H(k+1) from the two cycles' targets."""
    model, design, T, make = pssc_base
    P = make(N=N, objective=objective, solver=solver)
    rng = np.random.default_rng(7)
    checked = 0
    for _ in range(30):
        y_end = rng.uniform([-1.5, -40.0], [1.5, 40.0])
        x = design.Mx @ (y_end + rng.uniform([-1, -20], [1, 20])) + rng.normal(size=4) * [0.2, 2.0, 8.0, 2.0]
        traj = [y_end + rng.uniform([-1.0, -25.0], [1.0, 25.0]) for _ in range(N)] + [y_end]
        U, xN = dsmc_rollout(model, design, x, traj)
        if not (T.contains(np.r_[xN, y_end], tol=-1e-6) and np.all(U > pssc_base.u_lo - model.u0)
                and np.all(U < pssc_base.u_hi - model.u0)):
            continue                                   # something binds: the equality does not apply
        delta = np.concatenate([t - y_end for t in traj[:N]])
        r = P.solve(x, y_end, delta)
        assert r.ok, r.message
        np.testing.assert_allclose(r.U, U, atol=1e-5, rtol=0)
        np.testing.assert_allclose(r.u, design.u_eq(x, traj[0], traj[1]), atol=1e-5, rtol=0)
        np.testing.assert_allclose(r.y_tilde, y_end, atol=1e-5)
        np.testing.assert_allclose(P.xi_sequence(x, r.U, r.y_tilde, delta), 0.0, atol=1e-5)
        checked += 1
    assert checked >= 10


def test_dsmc_preview_is_eq7_as_printed(pssc_base):
    model, design, T, make = pssc_base
    d = DSMC(model, np.diag([-0.5, -0.5]), pssc_base.u_lo, pssc_base.u_hi, design=design)
    rng = np.random.default_rng(3)
    for _ in range(10):
        x, hk, hk1 = rng.normal(size=4), rng.normal(size=2), rng.normal(size=2)
        d.load_vectors(x, hk1, hk - hk1)
        expected = -np.linalg.solve(design.G @ model.B, (design.G @ model.A + design.beta @ design.G) @ x
                                    - (hk1 + design.beta @ hk))
        np.testing.assert_allclose(d.vector, expected, rtol=1e-12, atol=1e-12)


def _settled_run(model, settings, targets, preview_list):
    """Closed loop on the linear model; targets[k] = target of cycle k+1 (held past the end)."""
    c = CycleController(model, settings)
    x = np.zeros(model.n)
    out = []
    for k in range(len(targets) - 1):
        y = model.C @ x + model.y0
        fut = [targets[min(k + 1 + j, len(targets) - 1)] for j in range(1, 11)] if preview_list else []
        o = c.step(y[0], y[1], *targets[k], [f[0] for f in fut], [f[1] for f in fut])
        out.append((o.SOI, o.FQ, o.CA50_adm, o.IMEP_adm, o.T_soc_est, o.P_soc_est, o.status))
        x = model.A @ x + model.B @ (np.array([o.SOI, o.FQ]) - model.u0)
    return out


@pytest.mark.parametrize("law", ["pssc", "dsmc"])
def test_constant_targets_preview_changes_nothing(pssc_base, law):
    model = pssc_base[0]
    targets = [(8.0, 640.0)] * 60
    a = _settled_run(model, ControllerSettings(law=law, preview=0), targets, False)
    b = _settled_run(model, ControllerSettings(law=law, preview=10), targets, True)
    assert a == b                                       # bit for bit


def test_preview_at_a_step_pssc_equals_dsmc_and_does_not_anticipate(pssc_base):
    """A reachable target step (nothing binds): preview changes the commands from the step on (Eq. 7's
    H(k) = y_d(k)), the paper PSSC with preview moves no earlier than the DSMC with preview and equals it
    every cycle (Eq. 20's cost is zero on the DSMC trajectory), so the step is not anticipated."""
    model = pssc_base[0]
    targets = [(6.0, 600.0)] * 10 + [(7.0, 640.0)] * 10
    runs = {(law, pv): np.array(_settled_run(model, ControllerSettings(law=law, preview=pv), targets, True))
            for law in ("pssc", "dsmc") for pv in (0, 5)}
    for law in ("pssc", "dsmc"):
        a, b = runs[law, 0], runs[law, 5]
        np.testing.assert_allclose(b[:10], a[:10], rtol=0, atol=1e-9)      # nothing moves before the step
        assert abs(b[10, 0] - a[10, 0]) > 1.0                              # the step cycle: H(k) = y_d(k)
    assert np.all(runs["pssc", 5][:, 6] == 0)
    np.testing.assert_allclose(runs["pssc", 5][:, :2], runs["dsmc", 5][:, :2], rtol=0, atol=1e-8)


PLUS = dict(PSSC_PLUS)      # the PSSC+ preset: preview, tracking and move cost, offset-free filter


@pytest.mark.parametrize("extra", [{}, PLUS], ids=["pssc", "pssc+"])
def test_1000_cycles_random_steps_with_preview_feasible_and_in_the_box(pssc_base, extra):
    """Random targets inside and outside the admissible set, previewed: the QP is feasible every
    cycle (no fallback), every command inside the box to 1e-7."""
    model = pssc_base[0]
    s = ControllerSettings(**{"preview": 5, **extra})
    c = CycleController(model, s)
    rng = np.random.default_rng(2018)
    levels = []
    while len(levels) < 1011:
        yd = (rng.uniform(-2.0, 25.0), rng.uniform(350.0, 950.0))   # many beyond the box's reach
        levels += [yd] * int(rng.integers(1, 12))
    x = model.x0 - model.x0
    worst, flagged = 0.0, 0
    for k in range(1000):
        y = model.C @ x + model.y0
        fut = levels[k + 1:k + 11]
        o = c.step(y[0], y[1], *levels[k], [f[0] for f in fut], [f[1] for f in fut])
        flagged |= o.status & (Status.FALLBACK_SHIFTED | Status.FALLBACK_DSMC | Status.INTERNAL_ERROR)
        u = np.array([o.SOI, o.FQ])
        assert np.all(np.isfinite(u))
        worst = max(worst, float(np.max(np.r_[pssc_base.u_lo - u, u - pssc_base.u_hi])))
        x = model.A @ x + model.B @ (u - model.u0) + rng.normal(size=model.n) * [0.05, 0.5, 2.0, 0.5]
    assert flagged == 0
    assert worst <= 1e-7


def _eq20_clarabel(model, design, T, N, x, yd, ylo, yhi, ulo, uhi):
    """Eq. 20 as printed, written independently of pssc.py: variables [X (N n), U (N m), y~, t, tau],
    min tau + 1't, ||Xi||_2 <= tau, |y~ - y_d| <= t, dynamics as equalities, boxes, [x(k+N); y~] in T.
    Xi = [xi(k) .. xi(k+N-1)] (pssc.py's indexing; xi(k+N) vanishes under the terminal law)."""
    import clarabel
    n, m = model.n, model.m
    nx, nu = N * n, N * m
    iX, iU, iy, it, itau = 0, nx, nx + nu, nx + nu + m, nx + nu + 2 * m
    nv = itau + 1
    S = design.G @ model.A + design.beta @ design.G
    rows_eq, b_eq = [], []
    for i in range(N):                 # x(k+i+1) - A x(k+i) - B u(k+i) = 0, x(k) given
        R = np.zeros((n, nv))
        R[:, iX + i * n:iX + (i + 1) * n] = np.eye(n)
        R[:, iU + i * m:iU + (i + 1) * m] = -model.B
        if i > 0:
            R[:, iX + (i - 1) * n:iX + i * n] = -model.A
            b_eq.append(np.zeros(n))
        else:
            b_eq.append(model.A @ x)
        rows_eq.append(R)
    ineq, b_in = [], []

    def le(R, b):
        ineq.append(R)
        b_in.append(b)
    for i in range(N):
        E = np.zeros((m, nv))
        E[:, iU + i * m:iU + (i + 1) * m] = np.eye(m)
        le(E, uhi)
        le(-E, -ulo)
    for i in range(N - 1):
        E = np.zeros((m, nv))
        E[:, iX + i * n:iX + (i + 1) * n] = model.C
        le(E, yhi)
        le(-E, -ylo)
    E = np.zeros((T.n_rows, nv))
    E[:, iX + (N - 1) * n:iX + N * n] = T.F[:, :n]
    E[:, iy:iy + m] = T.F[:, n:]
    le(E, T.f)
    E = np.zeros((m, nv))
    E[:, iy:iy + m] = np.eye(m)
    E[:, it:it + m] = -np.eye(m)
    le(E.copy(), yd)                   # y~ - t <= y_d
    E[:, it:it + m] = np.eye(m)
    le(-E, -yd)                        # y~ + t >= y_d
    soc = np.zeros((1 + nu, nv))
    soc_b = np.zeros(1 + nu)
    soc[0, itau] = -1.0
    Ib = np.eye(m) + design.beta
    for i in range(N):                 # xi(k+i) = S x(k+i) + GB u(k+i) - (I + beta) y~
        r = slice(1 + i * m, 1 + (i + 1) * m)
        if i == 0:
            soc_b[r] = S @ x
        else:
            soc[r, iX + (i - 1) * n:iX + i * n] = -S
        soc[r, iU + i * m:iU + (i + 1) * m] = -design.G @ model.B
        soc[r, iy:iy + m] = Ib
    A = np.vstack(rows_eq + ineq + [soc])
    b = np.concatenate(b_eq + b_in + [soc_b])
    q = np.zeros(nv)
    q[it:it + m] = 1.0
    q[itau] = 1.0
    st = clarabel.DefaultSettings()
    st.verbose = False
    cones = [clarabel.ZeroConeT(N * n), clarabel.NonnegativeConeT(sum(len(v) for v in b_in)),
             clarabel.SecondOrderConeT(1 + nu)]
    sol = clarabel.DefaultSolver(sp.csc_matrix((nv, nv)), q, sp.csc_matrix(A), b, cones, st).solve()
    assert str(sol.status).endswith("Solved")
    z = np.asarray(sol.x)
    return z[iU:iU + m], z[iy:iy + m], sol.obj_val


def test_eq20_as_printed_with_unit_weights_matches_an_independent_formulation(pssc_base):
    """objective = socp, xi_weight = offset_weight = 1 (the paper's W = I, c = 1) is Eq. 20."""
    model, design, T, make = pssc_base
    ylo, yhi = pssc_base.y_lo - model.y0, pssc_base.y_hi - model.y0
    ulo, uhi = pssc_base.u_lo - model.u0, pssc_base.u_hi - model.u0
    P = PSSC(design, T, 5, ulo, uhi, ylo, yhi, objective="socp", solver="clarabel", xi_weight=(1.0, 1.0),
             offset_weight=(1.0, 1.0))
    rng = np.random.default_rng(20)
    cases = [(rng.normal(size=4) * [1.0, 5.0, 20.0, 10.0], rng.uniform([-3, -80], [3, 80])) for _ in range(3)]
    cases.append((np.zeros(4), np.array([0.0, 600.0])))          # IMEP far beyond the box's reach
    cases.append((np.zeros(4), np.array([30.0, 0.0])))           # CA50 beyond CA50_max
    for x, yd in cases:
        r = P.solve(x, yd)
        assert r.ok, r.message
        u_ref, y_ref, obj_ref = _eq20_clarabel(model, design, T, 5, x, yd, ylo, yhi, ulo, uhi)
        obj = np.linalg.norm(P.xi_sequence(x, r.U, r.y_tilde)) + np.abs(r.y_tilde - yd).sum()
        assert obj == pytest.approx(obj_ref, rel=1e-5, abs=1e-6)
        np.testing.assert_allclose(r.y_tilde, y_ref, atol=1e-3)
        np.testing.assert_allclose(r.u, u_ref, atol=1e-3)


def test_admissible_target_is_the_weighted_l1_projection_onto_the_steady_states_of_T(pssc_base):
    """Against an LP over the steady states: min c'|y - y_d| s.t. [Mx y; y] in T."""
    from scipy.optimize import linprog
    model, design, T, make = pssc_base
    P = make(N=5)
    F = T.F[:, :4] @ design.Mx + T.F[:, 4:]
    c = P.offset_weight
    rng = np.random.default_rng(11)
    outside = 0
    for _ in range(40):
        yd = rng.uniform([-6.0, -250.0], [12.0, 350.0])
        y = P.admissible_target(yd)
        res = linprog(np.r_[0.0, 0.0, c], A_ub=np.block([[F, np.zeros((len(F), 2))], [np.eye(2), -np.eye(2)],
                                                          [-np.eye(2), -np.eye(2)]]),
                      b_ub=np.r_[T.f, yd, -yd], bounds=[(None, None)] * 2 + [(0, None)] * 2, method="highs")
        assert res.status == 0
        assert c @ np.abs(y - yd) == pytest.approx(res.fun, rel=1e-9, abs=1e-9)
        assert np.all(F @ y <= T.f + 1e-7)
        outside += res.fun > 1e-9
        if res.fun <= 1e-12:
            assert np.array_equal(y, yd)                  # admissible targets are left exactly as they are
    assert 8 <= outside <= 32


def test_filter_noise_parameters_set_q_and_r(pssc_base):
    model = pssc_base[0]
    c = CycleController(model, ControllerSettings(process_std_CA50=0.3, meas_std_IMEP=25.0))
    Q = np.diag([0.0, 5.0, 20.0, 0.0]) ** 2 + model.C.T @ np.diag([0.3 ** 2, 5.0 ** 2]) @ model.C
    np.testing.assert_array_equal(c.kf.Q, Q)
    np.testing.assert_array_equal(c.kf.R, np.diag([1.0, 25.0 ** 2]))
    d = CycleController(model, ControllerSettings())
    np.testing.assert_array_equal(d.kf.Q, np.diag([0.5, 5.0, 20.0, 5.0]) ** 2)   # today's values, bit for bit
    assert not np.allclose(c.kf.M_steady, d.kf.M_steady)


def _cost_rows_by_simulation(model, design, x, u_prev, traj, W, Wt, Wm):
    """PSSC+'s cost rows for the plan U with y~ = traj[N], written independently of pssc.py by simulating
    the model: [W xi(k+i); Wt (C x(k+i+1) - traj[i+1]); Wm (u(k+i) - u(k+i-1))], i = 0..N-1, as an affine
    map of U: returns (A_ls, b_ls) with rows = A_ls U - b_ls."""
    n, m = model.n, model.m
    N = len(traj) - 1
    S = design.G @ model.A + design.beta @ design.G

    def rows(U):
        xs, out_xi, out_e, out_du = np.asarray(x, float), [], [], []
        prev = np.asarray(u_prev, float)
        for i in range(N):
            u = U[i * m:(i + 1) * m]
            out_xi.append(W * (S @ xs + design.G @ model.B @ u - traj[i + 1] - design.beta @ traj[i]))
            xs = model.A @ xs + model.B @ u
            out_e.append(Wt * (model.C @ xs - traj[i + 1]))
            out_du.append(Wm * (u - prev))
            prev = u
        return np.concatenate(out_xi + out_e + out_du)
    b = -rows(np.zeros(N * m))
    A = np.column_stack([rows(np.eye(N * m)[j]) + b for j in range(N * m)])
    return A, b


@pytest.mark.parametrize("objective,solver", [("qp", "daqp"), ("socp", "clarabel")])
def test_move_cost_optimum_is_the_least_squares_plan_where_nothing_binds(pssc_base, objective, solver):
    """PSSC+ cost ||W Xi||^2 + ||Wt E||^2 + ||Wm dU||^2 (socp: its norm) along a previewed step, with
    u(k-1) given: where nothing binds and y~ = y_d(k+N), the plan is the least-squares minimiser of
    those rows (an independent simulation), and it moves u(k) although the step comes at k+2."""
    model, design, T, make = pssc_base
    W, Wt, Wm = np.array([1.0, 0.1]), np.array([1.0, 0.1]), np.array([0.05, 0.5])
    P = make(N=5, objective=objective, solver=solver, track_weight=Wt, move_weight=Wm)
    assert P.uses_last_input and not make(N=5).uses_last_input
    rng = np.random.default_rng(11)
    checked = 0
    for _ in range(20):
        y0 = rng.uniform([-1.0, -30.0], [1.0, 30.0])
        y1 = y0 + rng.uniform([-0.8, -30.0], [0.8, 30.0])
        traj = [y0, y0, y1, y1, y1, y1]                      # y_d(k) .. y_d(k+5): a step at cycle k+2
        x = design.Mx @ y0
        u_prev = design.Mu @ y0                              # the steady input of y0
        A, b = _cost_rows_by_simulation(model, design, x, u_prev, traj, W, Wt, Wm)
        U = np.linalg.lstsq(A, b, rcond=None)[0].reshape(5, 2)
        xN = P.predict(x, U)[-1]
        if not (T.contains(np.r_[xN, y1], tol=-1e-6) and np.all(U > pssc_base.u_lo - model.u0) and np.all(U < pssc_base.u_hi - model.u0)):
            continue
        delta = np.concatenate([t - y1 for t in traj[:5]])
        r = P.solve(x, y1, delta, u_prev)
        assert r.ok, r.message
        np.testing.assert_allclose(r.y_tilde, y1, atol=1e-5)
        np.testing.assert_allclose(r.U, U, atol=1e-4, rtol=0)
        assert np.max(np.abs(U[0] - u_prev)) > 1e-4          # the first move precedes the step
        checked += 1
    assert checked >= 10


def test_move_weight_zero_is_eq20_bit_for_bit(pssc_base):
    """move_weight 0 adds no cost rows: the PSSC and its closed loop are Eq. 20's, bit for bit."""
    model, design, T, make = pssc_base
    a, b = make(N=5, move_weight=[0.0, 0.0]), make(N=5)
    assert a.n_cost_rows == b.n_cost_rows and np.array_equal(a.H, b.H) and np.array_equal(a.vector_map, b.vector_map)
    targets = [(6.0, 600.0)] * 10 + [(7.0, 640.0)] * 10
    s = dict(preview=5, track_weight_CA50=1.0, track_weight_IMEP=0.1)
    assert _settled_run(model, ControllerSettings(**s), targets, True) == \
        _settled_run(model, ControllerSettings(**s, move_weight_SOI=0.0, move_weight_FQ=0.0), targets, True)


def test_move_weight_moves_the_inputs_before_a_previewed_step(pssc_base):
    """Closed loop on the model, PSSC+ weights (psscplus_fmu.PSSC_PLUS): with a move weight the inputs
    start moving before a reachable step (preview), without one they move in the step's cycle."""
    model = pssc_base[0]
    targets = [(6.0, 600.0)] * 30 + [(7.0, 640.0)] * 12     # out[k]: the command with target targets[k]
    plus = {k: v for k, v in PSSC_PLUS.items() if not k.startswith(("meas_", "dist_", "offset_free"))}
    assert plus["move_weight_SOI"] > 0 and plus["move_weight_FQ"] > 0
    for mw, first in ((True, None), (False, 30)):
        s = plus if mw else {**plus, "move_weight_SOI": 0.0, "move_weight_FQ": 0.0}
        u = np.array(_settled_run(model, ControllerSettings(**s), targets, True))[:, :2]
        moved = np.flatnonzero(np.max(np.abs(np.diff(u, axis=0)), axis=1) > 1e-3) + 1   # u[k] != u[k-1]
        before = [k for k in moved if 20 <= k < 30]
        if mw:
            assert before, "no input move before the step"
        else:
            assert not before and moved[moved >= 20][0] == first
