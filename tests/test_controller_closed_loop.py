"""Closed loop on the linear model: 1,000 cycles feasible, inputs in bounds, convergence to the
(closest) admissible target computed independently by an LP."""
import zlib

import numpy as np
import pytest
from scipy.optimize import linprog

from fmu_controller.controller import ControllerSettings, CycleController, Status
from fmu_controller.linear_model import synthetic_rcci_model

S = ControllerSettings()
TARGETS = {
    "admissible": (9.0, 650.0),
    "imep_too_high": (6.0, 900.0),       # needs FQ > FQ_max
    "imep_too_low": (12.0, 400.0),       # needs FQ < FQ_min
    "ca50_too_late": (30.0, 600.0),      # beyond CA50_max = 25
}


def closest_admissible(model, yd, S=S):
    """argmin_y c'|y - y_d| over model steady states with lam-contracted input/output boxes."""
    lam = S.lam
    n, m = model.n, model.m
    c = np.array([S.offset_weight_CA50, S.offset_weight_IMEP])
    u_lo, u_hi = np.array([S.SOI_min, S.FQ_min]) - model.u0, np.array([S.SOI_max, S.FQ_max]) - model.u0
    y_lo, y_hi = np.array([S.CA50_min, S.IMEP_min]) - model.y0, np.array([S.CA50_max, S.IMEP_max]) - model.y0
    ydd = np.asarray(yd) - model.y0
    # variables v = [x_s (n), u_s (m), t (m)]
    A_eq = np.hstack([model.A - np.eye(n), model.B, np.zeros((n, m))])
    Cx = np.hstack([model.C, np.zeros((m, 2 * m))])
    It = np.hstack([np.zeros((m, n + m)), np.eye(m)])
    A_ub = np.vstack([Cx - It, -Cx - It, Cx, -Cx])
    b_ub = np.r_[ydd, -ydd, lam * y_hi, -lam * y_lo]
    bounds = [(None, None)] * n + list(zip(lam * u_lo, lam * u_hi)) + [(0, None)] * m
    res = linprog(np.r_[np.zeros(n + m), c], A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=np.zeros(n),
                  bounds=bounds, method="highs")
    assert res.status == 0
    y = model.C @ res.x[:n] + model.y0
    return y, res.fun


def run(ctrl, model, x_init, yd, cycles=1000, init_filter_at_truth=True):
    x = np.array(x_init, float)
    if init_filter_at_truth:
        ctrl.kf.reset(x)
    worst_u = 0.0
    statuses = []
    for _ in range(cycles):
        y = model.C @ x + model.y0
        o = ctrl.step(y[0], y[1], *yd)
        statuses.append(o.status)
        u = np.array([o.SOI, o.FQ])
        worst_u = max(worst_u, np.max(np.r_[[S.SOI_min, S.FQ_min] - u, u - [S.SOI_max, S.FQ_max]]))
        x = model.A @ x + model.B @ (u - model.u0)
    return x, o, np.array(statuses), worst_u


@pytest.fixture(scope="module")
def model():
    return synthetic_rcci_model()


@pytest.fixture(scope="module")
def controllers(model):
    return {"qp": CycleController(model, ControllerSettings()),
            "socp": CycleController(model, ControllerSettings(objective="socp", solver="clarabel"))}


def feasible_initial_states(ctrl, rng, k):
    """Random states x with [x; y~] in T for some y~ (hence the PSSC is feasible)."""
    T, design = ctrl.T, ctrl.design
    out = []
    while len(out) < k:
        yt = rng.uniform([-6.0, -120.0], [10.0, 230.0])
        x = design.Mx @ yt + rng.normal(size=4) * [1.0, 10.0, 40.0, 10.0]
        if T.contains(np.r_[x, yt]):
            out.append(x)
    return out


@pytest.mark.parametrize("target", list(TARGETS))
def test_closed_loop_1000_cycles(model, controllers, target):
    ctrl = controllers["qp"]
    yd = TARGETS[target]
    y_star, cost_star = closest_admissible(model, yd)
    rng = np.random.default_rng(zlib.crc32(target.encode()))  # hash(str) differs per process
    for x_init in feasible_initial_states(ctrl, rng, 2):
        ctrl.reset()
        x, o, st, worst_u = run(ctrl, model, x_init, yd)
        assert np.all(st == Status.OK), f"non-OK status {set(st.tolist())}"
        assert worst_u <= 1e-7
        y = model.C @ x + model.y0
        np.testing.assert_allclose(y, y_star, atol=1e-5, rtol=0)
        np.testing.assert_allclose([o.CA50_adm, o.IMEP_adm], y_star, atol=1e-5, rtol=0)
        if target == "admissible":
            np.testing.assert_allclose(y, yd, atol=1e-6, rtol=0)
        cost = S.offset_weight_CA50 * abs(y[0] - yd[0]) + S.offset_weight_IMEP * abs(y[1] - yd[1])
        assert cost == pytest.approx(cost_star, abs=1e-6)


def test_socp_closed_loop_agrees_with_qp(model, controllers):
    """Exact-norm SOCP and squared-norm QP: same feasibility, same limit (state tolerance)."""
    for target in ("admissible", "imep_too_high"):
        yd = TARGETS[target]
        res = {}
        for name in ("qp", "socp"):
            ctrl = controllers[name]
            ctrl.reset()
            x, o, st, worst_u = run(ctrl, model, np.zeros(4), yd, cycles=300 if name == "socp" else 1000)
            assert np.all(st == Status.OK) and worst_u <= 1e-7
            res[name] = x
        err = np.max(np.abs(res["socp"] - res["qp"]) / [1.0, 10.0, 10.0, 10.0])
        print(f"\n{target}: SOCP vs QP final state, scaled max diff {err:.2e}")
        assert err < 1e-4


def test_target_changes_and_dsmc_comparison(model):
    """Piecewise targets; the saturated DSMC leaves an offset where the PSSC reaches the closest
    admissible point (the paper's Fig. 3 situation, FQ_min = 19)."""
    s = ControllerSettings(FQ_min=19.0)
    pssc = CycleController(model, s)
    dsmc = CycleController(model, ControllerSettings(FQ_min=19.0, law="dsmc"))
    yd = (7.0, 520.0)                       # IMEP 520 kPa needs FQ < 19
    xp, op, stp, wp = run(pssc, model, np.zeros(4), yd, cycles=200)
    xd, od, std, wd = run(dsmc, model, np.zeros(4), yd, cycles=200)
    assert np.all(stp == 0) and wp <= 1e-7 and wd <= 1e-7
    assert np.all(std[-10:] & Status.SATURATED)
    yp = model.C @ xp + model.y0
    yds = model.C @ xd + model.y0
    # u0 (FQ 18) is outside this box, so T contracts around the Chebyshev centre of the admissible
    # steady states, not the operating point: compare with the uncontracted optimum within (1 - lam)
    y_star, cost_star = closest_admissible(model, yd, ControllerSettings(FQ_min=19.0, lam=1.0 - 1e-12))
    print(f"\nFQ_min = 19: PSSC limit {yp}, uncontracted closest admissible {y_star}")
    assert abs(yp[0] - y_star[0]) < 1e-5 and abs(yp[1] - y_star[1]) < 0.01 * 33 * 9
    cost_d = abs(yds[0] - yd[0]) + 0.1 * abs(yds[1] - yd[1])
    assert cost_d > cost_star + 0.1        # DSMC: saturated FQ and an extra CA50 offset


@pytest.mark.parametrize("law,seed,cycles", [("pssc", 4, 600), ("dsmc", 6, 400)])
@pytest.mark.parametrize("offset_free", [False, True])
def test_fused_route_matches_separate_route(model, law, seed, cycles, offset_free):
    """step() stage 2: the fused filter + law-vector product (steady filter) gives the same outputs as
    kf.correct followed by the law's own vector computation (PSSC with daqp, DSMC)."""
    fast = CycleController(model, ControllerSettings(offset_free=offset_free, law=law))
    slow = CycleController(model, ControllerSettings(offset_free=offset_free, law=law), fused=False)
    assert fast.fused and not slow.fused
    rng = np.random.default_rng(seed)
    x = np.zeros(4)
    worst = 0.0
    for k in range(cycles):
        yd = list(TARGETS.values())[(k // 50) % len(TARGETS)]
        y = model.C @ x + model.y0 + rng.normal(size=2) * [0.5, 5.0]
        a, b = fast.step(y[0], y[1], *yd), slow.step(y[0], y[1], *yd)
        va = np.array([a.SOI, a.FQ, a.CA50_adm, a.IMEP_adm, a.T_soc_est, a.P_soc_est])
        vb = np.array([b.SOI, b.FQ, b.CA50_adm, b.IMEP_adm, b.T_soc_est, b.P_soc_est])
        assert a.status == b.status
        np.testing.assert_allclose(va, vb, atol=1e-8)
        worst = max(worst, np.max(np.abs(va - vb)))
        x = model.A @ x + model.B @ (va[:2] - model.u0) + rng.normal(size=4) * [0.2, 2.0, 8.0, 2.0]
    assert worst < 1e-8
    if law == "pssc":
        np.testing.assert_allclose(fast.plan, slow.plan, atol=1e-8)


IDENTIFIED = __import__("pathlib").Path(__file__).resolve().parents[1] / "fmu_controller" / "data" / "rcci_linear.json"


@pytest.mark.skipif(not IDENTIFIED.exists(), reason="identified model not present")
def test_identified_model_closed_loop():
    """The shipped identified model: T builds, 1000 cycles OK, limits = LP closest admissible points."""
    from fmu_controller.linear_model import LinearModel
    m = LinearModel.from_json(IDENTIFIED)
    ctrl = CycleController(m, ControllerSettings())
    print(f"\nidentified model: T {ctrl.T.compute_time * 1e3:.0f} ms, {ctrl.T.iterations} iterations, "
          f"{ctrl.T.n_rows} rows")
    y0 = m.y0
    for yd in ((y0[0] + 0.5, y0[1] + 50.0), (y0[0] - 1.5, y0[1] + 300.0), (y0[0] + 2.0, y0[1] - 200.0)):
        ctrl.reset()
        x, o, st, worst_u = run(ctrl, m, np.zeros(m.n), yd, cycles=1000)
        assert np.all(st == Status.OK) and worst_u <= 1e-7
        y_star, _ = closest_admissible(m, yd)
        np.testing.assert_allclose(m.C @ x + m.y0, y_star, atol=1e-5)
