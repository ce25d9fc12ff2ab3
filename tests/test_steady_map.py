"""PSSC+ ``steady_map``: the design model corrected by the plant's steady-state map (fmu_controller/steady_map.py)."""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from fmu_controller.controller import ControllerSettings, CycleController, Status
from fmu_controller.linear_model import LinearModel
from fmu_controller.psscplus_fmu import PSSC_PLUS
from fmu_controller.steady_map import MAP_KEY, SteadyStateMap

MODEL = Path(__file__).resolve().parents[1] / "models" / "rcci_linear.json"
PLUS = ControllerSettings(**{k: v for k, v in PSSC_PLUS.items()}, FQ_min=15.0)


def with_map(model: LinearModel, values, lag=None) -> LinearModel:
    """``model`` with a steady-state map whose outputs are ``values(SOI, FQ)`` -> (CA50, IMEP) on a grid
    (``lag``: the lag weight w per output, None: no weights in the file)."""
    soi, fq = np.linspace(18, 62, 23), np.linspace(12, 26, 22)
    S, F = np.meshgrid(soi, fq, indexing="ij")
    ca50, imep = values(S, F)
    meta = dict(model.meta, **{MAP_KEY: {"grid": {"SOI": soi.tolist(), "FQ": fq.tolist()},
                                         "values": {"CA50": ca50.tolist(), "IMEP": imep.tolist()}}})
    if lag is not None:
        meta[MAP_KEY]["lag_weights"] = {n: [1.0 - w, w] for n, w in zip(("CA50", "IMEP"), lag)}
    return replace(model, meta=meta)


def linear_steady_state(model):
    K, y0, u0 = model.dc_gain(), model.y0, model.u0
    return lambda S, F: (y0[0] + K[0, 0] * (S - u0[0]) + K[0, 1] * (F - u0[1]),
                         y0[1] + K[1, 0] * (S - u0[0]) + K[1, 1] * (F - u0[1]))


def test_committed_model_map_is_the_plant_and_zero_error_at_the_operating_point():
    model = LinearModel.from_json(MODEL)
    ssm = SteadyStateMap.from_model(model)
    assert ssm is not None
    assert np.all(np.abs(ssm.error(model.u0[None])) < [0.02, 0.3])     # the model is exact at its own point
    # the model's error on our plant: the model is 0.4 CAD early at the 680 kPa inputs, right at 560 kPa
    e680, e560 = ssm.error(np.array([[52.85, 21.59], [42.0, 17.80]]))[:, 0]
    assert e680 < -0.3 and abs(e560) < 0.15


def test_bilinear_at_nodes_and_clipped_outside():
    model = LinearModel.from_json(MODEL)
    d = model.meta[MAP_KEY]
    ssm = SteadyStateMap.from_model(model)
    soi, fq = d["grid"]["SOI"], d["grid"]["FQ"]
    node = np.array([[soi[3], fq[5]]])
    lin = model.y0 + model.dc_gain() @ (node[0] - model.u0)
    expected = np.array([d["values"]["CA50"][3][5], d["values"]["IMEP"][3][5]]) - lin
    np.testing.assert_allclose(ssm.error(node)[0], expected, atol=1e-12)
    np.testing.assert_array_equal(ssm.error(np.array([[soi[0] - 30, fq[-1] + 5]])),
                                  ssm.error(np.array([[soi[0], fq[-1]]])))


def test_model_without_map_loads_and_steady_map_changes_nothing():
    model = LinearModel.from_json(MODEL)
    bare = replace(model, meta={k: v for k, v in model.meta.items() if k != MAP_KEY})
    assert SteadyStateMap.from_model(bare) is None
    a = CycleController(bare, PLUS)
    b = CycleController(bare, replace(PLUS, steady_map=False))
    for k in range(40):
        ref = (7.0, 600.0 if k < 20 else 560.0)
        oa = a.step(6.5 + 0.01 * k, 590.0 + k, *ref, [ref[0]] * 10, [ref[1]] * 10)
        ob = b.step(6.5 + 0.01 * k, 590.0 + k, *ref, [ref[0]] * 10, [ref[1]] * 10)
        assert (oa.SOI, oa.FQ, oa.CA50_adm, oa.IMEP_adm) == (ob.SOI, ob.FQ, ob.CA50_adm, ob.IMEP_adm)


def test_a_map_equal_to_the_model_changes_nothing():
    """e = 0 everywhere: the corrected model is the model, so the commands are the same (to rounding)."""
    model = LinearModel.from_json(MODEL)
    exact = with_map(model, linear_steady_state(model))
    assert np.abs(SteadyStateMap.from_model(exact).error(np.array([[25.0, 16.0], [55.0, 23.0]]))).max() < 1e-9
    a, b = CycleController(exact, PLUS), CycleController(exact, replace(PLUS, steady_map=False))
    for k in range(60):
        ref = (7.0, (600.0, 540.0, 680.0)[(k // 20) % 3])
        oa = a.step(7.0, ref[1], *ref, [ref[0]] * 10, [ref[1]] * 10)
        ob = b.step(7.0, ref[1], *ref, [ref[0]] * 10, [ref[1]] * 10)
        assert oa.SOI == pytest.approx(ob.SOI, abs=1e-7) and oa.FQ == pytest.approx(ob.FQ, abs=1e-7)


def closed_loop(model, plant_error, settings, cycles=80):
    """The design model as the plant, its output shifted by ``plant_error(u, u_before)`` (u: the input of
    the cycle, u_before: the one before); IMEP target steps 600 -> 680 -> 560 kPa at constant CA50 = 7 CAD.
    Returns the CA50 errors."""
    ctrl = CycleController(model, settings)
    x = np.zeros(model.n)
    u = u_before = model.u0.copy()
    errs = []
    targets = [600.0] * 20 + [680.0] * 30 + [560.0] * 30
    for k in range(cycles):
        y = model.C @ x + model.y0 + plant_error(u, u_before)
        errs.append(y[0] - 7.0)
        pv = targets[k + 2:k + 12] + [targets[-1]] * 10      # targets of cycles k+2 .. k+11
        out = ctrl.step(float(y[0]), float(y[1]), 7.0, targets[min(k + 1, cycles - 1)], [7.0] * 10, pv[:10])
        u_before, u = u, np.array([out.SOI, out.FQ])
        x = model.A @ x + model.B @ (u - model.u0)
    return np.array(errs)


def test_the_map_removes_the_load_dependent_model_error():
    """A plant whose steady CA50 differs from the model's by 0.01 CAD/kPa-equivalent of fuel (known on the
    map): with the map the CA50 error after the first cycle of each load step (the model's own dynamics,
    0.66 CAD either way) shrinks to a fraction; steady state is exact."""
    model = LinearModel.from_json(MODEL)

    def err(S, F):
        return 0.25 * (F - model.u0[1]) + 0.02 * (S - model.u0[0]), 0.0 * S

    mapped = with_map(model, lambda S, F: tuple(a + b for a, b in zip(linear_steady_state(model)(S, F), err(S, F))))

    def plant_error(u, u_before):
        return np.array(err(u[0], u[1]))

    with_ff = closed_loop(mapped, plant_error, PLUS)
    without = closed_loop(mapped, plant_error, replace(PLUS, steady_map=False))
    after = np.r_[21:50, 51:80]                                  # all but the first cycle of each step
    assert np.abs(with_ff[after]).max() < 0.3 * np.abs(without[after]).max()
    assert np.abs(with_ff[20:]).mean() < 0.5 * np.abs(without[20:]).mean()
    assert abs(with_ff[-5:]).max() < 1e-3 and abs(without[-5:]).max() < 0.05


def test_lag_weights_follow_an_error_that_appears_over_two_cycles():
    """A plant whose model error appears half in the cycle of the input, half one cycle later: the map with
    lag weight 0.5 (as ``rcci-cosim linearize`` fits it) leaves a smaller transient than the map without."""
    model = LinearModel.from_json(MODEL)

    def err(S, F):
        return 0.25 * (F - model.u0[1]) + 0.02 * (S - model.u0[0]), 0.0 * S

    def plant_error(u, u_before):
        return 0.5 * np.array(err(u[0], u[1])) + 0.5 * np.array(err(u_before[0], u_before[1]))

    values = lambda S, F: tuple(a + b for a, b in zip(linear_steady_state(model)(S, F), err(S, F)))  # noqa: E731
    lagged = closed_loop(with_map(model, values, lag=(0.5, 0.5)), plant_error, PLUS)
    static = closed_loop(with_map(model, values), plant_error, PLUS)
    assert SteadyStateMap.from_model(with_map(model, values, lag=(0.5, 0.5))).lag.tolist() == [0.5, 0.5]
    assert np.abs(lagged[20:]).mean() < 0.7 * np.abs(static[20:]).mean()
    assert abs(lagged[-5:]).max() < 1e-3


def test_admissible_targets_equals_the_projection_of_each_row():
    """The map's per-row targets are projected at once (pssc.admissible_targets): the same as row by row."""
    model = LinearModel.from_json(MODEL)
    pssc = CycleController(model, PLUS).pssc
    rng = np.random.default_rng(9)
    Y = np.column_stack([rng.uniform(-8, 15, 40), rng.uniform(-250, 250, 40)])   # many beyond the box's reach
    rows = np.array([pssc.admissible_target(y) for y in Y])
    np.testing.assert_array_equal(pssc.admissible_targets(Y), rows)
    assert 5 < int(np.sum(np.any(rows != Y, axis=1))) < 35                          # inside and outside both
    Yi = np.array([[0, 0], [12, 200], [-7, -240]])                                 # integer targets: float results
    np.testing.assert_array_equal(pssc.admissible_targets(Yi), [pssc.admissible_target(y) for y in Yi])


def test_corrections_reuse_an_error_only_for_the_same_input():
    """A cycle's inputs repeat (the held last move, the last commands) and a map evaluates each input once
    per call, keeping those of the last call: every correction equals the map's errors evaluated afresh."""
    model = LinearModel.from_json(MODEL)
    ssm, fresh = SteadyStateMap.from_model(model), SteadyStateMap.from_model(model)
    rng = np.random.default_rng(4)
    points = model.u0 + rng.uniform(-4, 4, (5, 2))
    for _ in range(30):                                  # overlapping inputs within and between calls
        U = points[rng.integers(0, len(points), 7)]
        U[3] += rng.choice([0.0, 1e-9])                  # a near repeat is a new input
        e = fresh.error(U)
        np.testing.assert_array_equal(ssm.corrections(U.tolist()), e[1:] + ssm.lag * (e[:-1] - e[1:]))


def test_corrections_reuse_a_known_error_only_for_the_same_first_input():
    """``known`` (the last cycle's second input and its error, ``second_error``) is used only for a first input
    equal to it: a known pair of another input, or with a wrong error, changes nothing unless the input is the
    same bits (the controller's u(k-2), evaluated as u(k-1) a cycle before)."""
    model = LinearModel.from_json(MODEL)
    ssm = SteadyStateMap.from_model(model)
    rng = np.random.default_rng(6)
    U = (model.u0 + rng.uniform(-4, 4, (7, 2))).tolist()
    plain = ssm.corrections(U)
    first = tuple(U[0])
    assert ssm.second_error == (tuple(U[1]), tuple(ssm.error(np.array([U[1]]))[0].tolist()))
    np.testing.assert_array_equal(ssm.corrections(U, ssm.second_error), plain)             # another input
    np.testing.assert_array_equal(ssm.corrections(U, ((first[0] + 1e-9, first[1]), (9.0, 9.0))), plain)
    wrong = ssm.corrections(U, (first, (9.0, 9.0)))                                      # the same input: used
    assert wrong[1:] == plain[1:] and wrong[0] != plain[0]


def test_the_controller_reusing_its_last_map_error_steps_as_one_restored_without_it():
    """The controller passes the map its last error (``known``) for the next step's u(k-2): each step equals,
    bit for bit, that of a new controller given the same state (which knows no error yet)."""
    model = LinearModel.from_json(MODEL)
    ctrl = CycleController(model, PLUS)
    rng = np.random.default_rng(7)
    for k in range(12):
        meas = (7.5 + rng.normal(0, 0.5), 640.0 + rng.normal(0, 10.0), 7.0 + k % 4, 650.0 - 5 * (k % 3))
        fresh = CycleController(model, PLUS)
        fresh.set_state(ctrl.get_state())
        a, b = ctrl.step(*meas), fresh.step(*meas)
        assert replace(a, solve_time=0.0, step_time=0.0) == replace(b, solve_time=0.0, step_time=0.0), k
        assert ctrl.get_state() == fresh.get_state(), k


def _map_at(ssm, u0, u, u_before):
    """The map's correction for one cycle: input u, the input before it u_before (deviations)."""
    return ssm.corrections([(np.asarray(u_before) + u0).tolist(), (np.asarray(u) + u0).tolist()])[0]


def _expected_map_errors(ssm, u0, state, N):
    """E[i] for y(k+i), i = 0..N, from a controller's saved ``state``: the map at u(k+i-1) with u(k+i-2)
    before it (u(k-2) = u_before, u(k-1) = u_last, then the plan shifted by one from plan_pos, its last
    move held; the last command without a plan)."""
    u_last, u_before = np.array(state["u_last"]), np.array(state["u_before"])
    if state["plan"] is not None:
        plan = np.array(state["plan"])
        ahead = [plan[min(state["plan_pos"] + 1 + j, N - 1)] for j in range(N)]
    else:
        ahead = [u_last] * N
    seq = [u_before, u_last] + ahead                     # u(k-2), u(k-1), u(k), .., u(k+N-1)
    return [_map_at(ssm, u0, seq[i + 1], seq[i]) for i in range(N + 1)]


@pytest.mark.parametrize("delay", [1, 3])
def test_map_errors_are_the_map_at_the_documented_inputs(delay):
    """E[i] (y(k+i), i = 0..N) is the map at u(k+i-1) with u(k+i-2) before it: u(k-1) the last command,
    u(k-2) the one before, u(k+j) the previous plan shifted by one cycle from its position (last move
    held; the last command without a plan); the measurement's at the command applied in its cycle
    (delay > 1: the oldest pending one, with itself before)."""
    model = LinearModel.from_json(MODEL)
    ctrl = CycleController(model, replace(PLUS, delay_cycles=delay))
    ssm, u0 = SteadyStateMap.from_model(model), model.u0
    for _ in range(4):                                   # a plan and, for delay > 1, pending commands
        ctrl.step(7.5, 640.0, 7.0, 650.0)
    N = ctrl.settings.N
    rng = np.random.default_rng(5)
    base = ctrl.get_state()
    for plan_pos, with_plan in ((0, True), (2, True), (N - 2, True), (0, False)):
        st = dict(base, u_last=rng.uniform(-3, 3, 2).tolist(), u_before=rng.uniform(-3, 3, 2).tolist(),
                  plan=rng.uniform(-3, 3, (N, 2)).tolist() if with_plan else None, plan_pos=plan_pos)
        if delay > 1:
            st["u_applied"] = rng.uniform(-3, 3, 2).tolist()
        ctrl.set_state(st)
        e_meas, E = ctrl._map_errors()
        u_last, u_before = np.array(st["u_last"]), np.array(st["u_before"])
        np.testing.assert_allclose(E, _expected_map_errors(ssm, u0, st, N), rtol=0, atol=1e-12)
        applied = (np.array(st["u_applied"]),) * 2 if delay > 1 else (u_last, u_before)
        np.testing.assert_allclose(e_meas, _map_at(ssm, u0, *applied), rtol=0, atol=1e-12)
        assert ctrl.get_state()["u_before"] == st["u_last"]          # consumed: the next step's u(k-2)


def test_state_without_u_before_and_bad_u_before():
    """A state saved before the map existed (no ``u_before``) restores it as the last command; a bad one
    is refused naming it."""
    model = LinearModel.from_json(MODEL)
    ctrl = CycleController(model, PLUS)
    ctrl.step(7.5, 640.0, 7.0, 650.0)
    st = ctrl.get_state()
    old = {k: v for k, v in st.items() if k != "u_before"}
    ctrl.set_state(old)
    assert ctrl.get_state()["u_before"] == st["u_last"]
    with pytest.raises(ValueError, match=r"^controller state u_before: shape \(3,\), expected \(2,\)$"):
        ctrl.set_state(dict(st, u_before=[0.0, 0.0, 0.0]))
    with pytest.raises(ValueError, match=r"^controller state u_before: not finite, \[nan, 0.0\]$"):
        ctrl.set_state(dict(st, u_before=[float("nan"), 0.0]))


@pytest.mark.parametrize("N", [2, 5])
def test_published_reference_and_filter_input_in_plant_terms(N, monkeypatch):
    """With the map the filter corrects with y - e_meas, and the admissible reference is published in
    plant terms: y~ (+ delta[1] with preview) + E[1] for the PSSC's plan (N > 1), + E[N] when the
    DSMC's or N = 1's reference is used, + the disturbance estimate, and only as far as the map reaches
    (the closest reachable output where it does not: 8.5 CAD at 700 kPa is beyond the plant). Checked cycle
    by cycle through a target step, with the PSSC failing on some cycles (no plan yet: the DSMC; else the
    shifted plan)."""
    model = LinearModel.from_json(MODEL)
    ctrl = CycleController(model, replace(PLUS, N=N))
    pssc, kf, n, m = ctrl.pssc, ctrl.kf, model.n, model.m
    ssm = SteadyStateMap.from_model(model)
    seen = {}
    real_solve, real_preview = pssc.solve_vectors, pssc.add_preview

    def solve_vectors():
        if seen["fail"]:
            return None, -1, "forced", np.nan
        z, st, why, obj = real_solve()
        seen["y_adm"] = z[pssc.nU:pssc.nU + m].copy()
        return z, st, why, obj

    def add_preview(delta):
        seen["delta"] = np.array(delta, float)
        return real_preview(delta)
    monkeypatch.setattr(pssc, "solve_vectors", solve_vectors)
    monkeypatch.setattr(pssc, "add_preview", add_preview)
    y0, C = model.y0, kf.C
    reach = SteadyStateMap.from_model(model).reachable_polygon(model, ctrl.u_min, ctrl.u_max)
    differs = from_dsmc = projected = 0
    for k in range(14):
        target = (7.0, 620.0) if k < 4 else (8.5, 700.0)
        y = np.array([7.2 + 0.05 * k, 630.0 - 2.0 * k])
        seen.update(delta=None, y_adm=None, fail=k in (0, 8))
        x_prior, before = kf.x_prior.copy(), ctrl.get_state()
        E = np.array(_expected_map_errors(ssm, model.u0, before, N))
        out = ctrl.step(y[0], y[1], *target, CA50_preview=[target[0]] * 10, IMEP_preview=[target[1]] * 10)
        assert not out.status & Status.INTERNAL_ERROR, out.message
        innovation = y - E[0] - y0 - C @ x_prior                      # the filter saw y - e_meas = y - E[0]
        np.testing.assert_allclose(kf.x_post, x_prior + kf.M_steady @ innovation, rtol=0, atol=1e-9)
        seen["from_dsmc"] = bool(out.status & Status.FALLBACK_DSMC)
        if out.status & (Status.FALLBACK_SHIFTED | Status.FALLBACK_DSMC) and before["y_adm_dev"] is not None:
            seen["y_adm"] = np.array(before["y_adm_dev"])             # the previous plan's reference
        elif seen["y_adm"] is None:                                   # the DSMC towards the law's target
            seen["y_adm"] = np.array(target) - E[N] - y0 - kf.x_post[n:]
        use_plan = not seen["from_dsmc"] and N > 1
        expected = seen["y_adm"] + E[1 if use_plan else N] + kf.x_post[n:] + y0
        if use_plan and seen["delta"] is not None:
            expected = expected + seen["delta"][m:2 * m]
        if not reach.contains(expected):
            expected = reach.closest_on_boundary(expected, (PLUS.offset_weight_CA50, PLUS.offset_weight_IMEP))
            projected += 1
        np.testing.assert_allclose([out.CA50_adm, out.IMEP_adm], expected, rtol=0, atol=1e-9)
        differs += bool(np.max(np.abs(E[1] - E[N])) > 1e-3 and np.max(np.abs(E[1])) > 1e-3)
        from_dsmc += bool(seen["from_dsmc"])
    assert differs >= 3 and from_dsmc >= 1            # E's rows differ, and the DSMC's reference was used
    assert projected >= 1                             # 8.5 CAD at 700 kPa: beyond the plant


def test_the_dsmc_fallback_publishes_its_reference_with_the_map_error_of_the_horizon_end(monkeypatch):
    """The DSMC's reference (the fallback's, the previous plan used up) is a steady target: published in
    plant terms with the map's error at the horizon's end, E[N], not with the plan's next cycle's E[1]
    (here a restored state whose last command is not the plan's last move, so the two differ)."""
    model = LinearModel.from_json(MODEL)
    N = 3
    ctrl = CycleController(model, replace(PLUS, N=N))
    for _ in range(3):
        ctrl.step(7.5, 640.0, 7.0, 650.0)
    st = ctrl.get_state()
    st = dict(st, plan_pos=N - 1, u_last=(np.array(st["plan"][-1]) + [2.0, -1.0]).tolist())
    ctrl.set_state(st)
    E = np.array(_expected_map_errors(SteadyStateMap.from_model(model), model.u0, st, N))
    assert np.max(np.abs(E[N] - E[1])) > 1e-2
    monkeypatch.setattr(ctrl.pssc, "solve_vectors", lambda: (None, -1, "forced", np.nan))
    out = ctrl.step(7.5, 640.0, 7.0, 650.0)
    assert out.status & Status.FALLBACK_DSMC
    reach = SteadyStateMap.from_model(model).reachable_polygon(model, ctrl.u_min, ctrl.u_max)
    expected = np.array(st["y_adm_dev"]) + E[N] + ctrl.kf.x_post[model.n:] + model.y0
    if not reach.contains(expected):
        expected = reach.closest_on_boundary(expected, (PLUS.offset_weight_CA50, PLUS.offset_weight_IMEP))
    np.testing.assert_allclose([out.CA50_adm, out.IMEP_adm], expected, rtol=0, atol=1e-9)


def test_map_without_preview_holds_the_target_over_the_horizon():
    """preview = 0 with the map: y_d(k) = y_d(k+1) = the target over the horizon (no error through a step)."""
    model = LinearModel.from_json(MODEL)
    ctrl = CycleController(model, replace(PLUS, preview=0))
    for k in range(8):
        out = ctrl.step(7.0 + 0.1 * k, 640.0, 7.0 if k < 3 else 8.0, 640.0 if k < 3 else 690.0)
        assert not out.status & Status.INTERNAL_ERROR, out.message


def test_reachable_polygon_of_a_linear_map_is_the_image_of_the_box():
    """A map equal to the model: the reachable outputs are the linear image of the input box, a point is
    inside exactly when the model's steady input for it lies in the box."""
    model = LinearModel.from_json(MODEL)
    model = with_map(model, linear_steady_state(model))
    lo, hi = np.array([20.0, 19.0]), np.array([60.0, 24.0])
    P = SteadyStateMap.from_model(model).reachable_polygon(model, lo, hi)
    Kinv = np.linalg.inv(model.dc_gain())
    rng = np.random.default_rng(3)
    for y in rng.uniform([-4.0, 560.0], [14.0, 760.0], (2000, 2)):
        u = model.u0 + Kinv @ (y - model.y0)
        margin = float(np.min(np.r_[u - lo, hi - u]))     # > 0 inside the box, < 0 outside
        if abs(margin) > 1e-6:
            assert P.contains(y) == (margin > 0), (y, u)


def test_reachable_polygon_of_the_committed_map_is_the_plant_at_the_box_edge():
    """FQ_min = 19 (Fig. 3): 9 CAD at 690 kPa needs SOI beyond 60 on the plant; the closest reachable
    output (weights 1/CAD, 0.1/kPa) is the plant's CA50 at SOI = 60 and 690 kPa, 8.21 CAD. The plant's
    steady outputs inside the box are inside."""
    from scipy.optimize import brentq

    from fmu_plant.engine import RCCIEngineModel
    model = LinearModel.from_json(MODEL)
    P = SteadyStateMap.from_model(model).reachable_polygon(model, [20.0, 19.0], [60.0, 24.0])
    assert not P.contains((9.0, 690.0))
    plant = RCCIEngineModel()
    fq = brentq(lambda f: plant.steady_state(60.0, f).IMEP - 690.0, 19.0, 24.0)
    edge = plant.steady_state(60.0, fq).CA50
    np.testing.assert_allclose(P.closest_on_boundary((9.0, 690.0), (1.0, 0.1)), (edge, 690.0), atol=0.01)
    assert 8.1 < edge < 8.3
    for soi, fq in ((25.0, 20.0), (40.0, 21.0), (55.0, 23.5), (37.8, 19.2)):
        r = plant.steady_state(soi, fq)
        assert P.contains((r.CA50, r.IMEP)), (soi, fq)


def test_the_published_admissible_reference_is_what_the_plant_reaches_on_the_map():
    """The paper PSSC (no steady_map) with FQ_min = 19 and the target 9 CAD / 690 kPa: admissible on the linear
    model, beyond the plant (SOI_max). The law is the one without the map, command for command; the published
    CA50_adm is the map's closest reachable output (the plant's 8.21 CAD at SOI_max), not 9. A reachable
    target is published as it is; the DSMC publishes its target; a model without a map publishes y~."""
    model = LinearModel.from_json(MODEL)
    bare = replace(model, meta={k: v for k, v in model.meta.items() if k != MAP_KEY})
    s = ControllerSettings(FQ_min=19.0)
    with_m, without = CycleController(model, s), CycleController(bare, s)
    dsmc = CycleController(model, replace(s, law="dsmc"))
    for k in range(12):
        target = (7.0, 640.0) if k < 4 else (9.0, 690.0)
        y = (6.0 + 0.1 * k, 630.0 + 2.0 * k)
        a, b, d = with_m.step(*y, *target), without.step(*y, *target), dsmc.step(*y, *target)
        assert (a.SOI, a.FQ) == (b.SOI, b.FQ)                                   # the same law
        assert (d.CA50_adm, d.IMEP_adm) == target
        if k < 4:
            assert (a.CA50_adm, a.IMEP_adm) == (b.CA50_adm, b.IMEP_adm) == target
        else:
            assert (b.CA50_adm, b.IMEP_adm) == pytest.approx(target, abs=1e-6)  # the model's y~: 9 CAD
            assert a.CA50_adm == pytest.approx(8.208, abs=0.005) and a.IMEP_adm == pytest.approx(690.0, abs=1e-6)


@pytest.mark.parametrize("preview", [0, 4])
def test_the_dsmc_with_the_map_tracks_the_plant_whose_steady_state_the_map_gives(preview):
    """The DSMC (Eq. 7) with ``steady_map``: on a plant whose steady state is the linear model's plus a
    constant (1.5 CAD, -40 kPa), the map's error, the targets are the model's (y_d - E) and the plant's
    outputs settle on the target; without the map they settle off it, by most of that constant."""
    base = LinearModel.from_json(MODEL)
    offset = (1.5, -40.0)
    lin = linear_steady_state(base)
    model = with_map(base, lambda S, F: tuple(v + o for v, o in zip(lin(S, F), offset)))
    target = base.y0 + np.array([1.0, 30.0])
    settled = {}
    for use_map in (True, False):
        ctrl = CycleController(model, ControllerSettings(law="dsmc", steady_map=use_map, preview=preview))
        x, out, ys = np.zeros(base.n), ctrl.initial_output(), []
        for _ in range(300):
            u = np.array([out.SOI, out.FQ])
            x = base.A @ x + base.B @ (u - base.u0)
            y = base.C @ x + base.y0 + offset
            out = ctrl.step(*y, *target, [target[0]] * preview, [target[1]] * preview)
            assert out.status & ~Status.SATURATED == 0, out.message
            ys.append(y)
        settled[use_map] = np.mean(ys[-50:], axis=0) - target
    np.testing.assert_allclose(settled[True], 0.0, atol=1e-6)
    # without the map: most of the constant (the filter's states take a part)
    assert settled[False][0] > 1.0 and settled[False][1] < -25.0


def test_the_map_error_is_the_bilinear_interpolation_of_its_nodes():
    """``e(u)`` against scipy's RegularGridInterpolator (linear) on the same nodes, both outputs: random inputs
    inside the cells, every node, and inputs beyond the grid on each side (clipped to its edge)."""
    from scipy.interpolate import RegularGridInterpolator
    ssm = SteadyStateMap.from_model(LinearModel.from_json(MODEL))
    g0, g1 = ssm.grids
    rng = np.random.default_rng(4)
    U = np.vstack([np.c_[rng.uniform(g0[0] - 5, g0[-1] + 5, 600), rng.uniform(g1[0] - 3, g1[-1] + 3, 600)],
                   np.stack(np.meshgrid(g0, g1, indexing="ij"), axis=-1).reshape(-1, 2)])
    inside = np.clip(U, [g0[0], g1[0]], [g0[-1], g1[-1]])
    assert (U != inside).any(axis=1).sum() > 100 and (U == inside).all(axis=1).sum() > 300
    for j in range(2):
        expected = RegularGridInterpolator((g0, g1), ssm.E[..., j])(inside)
        np.testing.assert_allclose(ssm.error(U)[:, j], expected, rtol=1e-12, atol=1e-12 * np.abs(ssm.E).max())
