"""CycleController without FMI, one property per test: the operating-point output, state restore,
preview of one target, the fallbacks and their status bits, saturation on the bound, solver options,
reset, and settings validation."""
import json
import math

import numpy as np
import pytest

from fmu_controller.controller import ControllerSettings, CycleController, Status, operating_point_output

from test_controller_cycle import SYN, independent_pssc, model_from, vals


def test_operating_point_output_finds_the_variables_by_name():
    """operating_point_output = the fresh controller's initial output, for a model with its states,
    inputs and outputs reordered too (x_operating_point_output mutants: a name lookup -> position)."""
    perm = model_from(SYN, [2, 3, 0, 1], [1, 0], [1, 0])
    for kw, u in (({}, (40.0, 18.0)), (dict(SOI_min=45.0, FQ_max=17.0), (45.0, 17.0))):
        s = ControllerSettings(law="dsmc", process_std=(20.0, 0.0, 0.0, 5.0), **kw)
        o = operating_point_output(perm, s)
        assert vals(o) == vals(CycleController(perm, s).initial_output())
        assert vals(o) == (*u, 7.0, 560.0, 900.0, 2500.0, 0)


def test_a_state_with_a_non_finite_command_or_reference_is_refused():
    """Outputs stay finite for a restored state too: set_state refuses NaN/inf outside the filter (a NaN
    ref_last, held under a rejected reference, gave CA50_adm = NaN before)."""
    a = CycleController(SYN, ControllerSettings(delay_cycles=2))
    a.step(7.0, 560.0, 8.0, 600.0)
    good = a.get_state()
    b = CycleController(SYN, ControllerSettings(delay_cycles=2))
    before = b.get_state()
    for key, value in (("u_last", [math.nan, 0.0]), ("ref_last", [7.0, math.inf]), ("y_adm_dev", [0.0, math.nan]),
                       ("pending", [[0.0, -math.inf]]), ("u_applied", [math.nan, 0.0]),
                       ("x_prev", [0.0, 0.0, math.nan, 0.0]), ("plan", [[0.0, 0.0]] * 4 + [[math.nan, 0.0]])):
        with pytest.raises(ValueError, match=f"^controller state {key}: not finite, "):
            b.set_state({**good, key: value})
        assert b.get_state() == before, key
    with pytest.raises(ValueError, match=r"^controller state ref_last: not finite, \[7\.0, inf\]$"):
        b.set_state({**good, "ref_last": [7.0, math.inf]})
    b.set_state({**good, "kf": {**good["kf"], "x_prior": [0.0, math.nan, 0.0, 0.0]}})   # a diverged filter
    o = b.step(7.0, 560.0, math.nan, 600.0)
    assert o.status == 2 | 32 and math.isfinite(o.CA50_adm) and (o.CA50_adm, o.IMEP_adm) == (8.0, 600.0)


def floats(v):
    return [floats(x) for x in v] if isinstance(v, list) else float(v)


def test_a_state_with_integer_entries_is_restored_as_floats():
    """A state written by hand (JSON integers) restores as the same numbers in float: saved again it
    is the float state, and a later reference of 8.5 CAD is not truncated to 8 (set_state mutants:
    np.array(v, dtype=float) -> np.array(v))."""
    a = CycleController(SYN, ControllerSettings(delay_cycles=2))
    a.step(7.0, 560.0, 8.0, 600.0)
    ints = {"u_last": [1, -2], "ref_last": [8, 600], "plan": [[1, 2]] * 5, "y_adm_dev": [1, 40],
            "pending": [[0, 1]], "u_applied": [0, 0], "x_prev": [0, 0, 0, 0]}
    state = {**a.get_state(), **ints}
    b = CycleController(SYN, ControllerSettings(delay_cycles=2))
    b.set_state(state)
    want = {**state, **{k: floats(v) for k, v in ints.items()}}
    assert json.dumps(b.get_state()) == json.dumps(want)
    d = CycleController(SYN, ControllerSettings(law="dsmc"))
    d.set_state({**d.get_state(), "ref_last": [8, 600]})
    o = d.step(7.0, 560.0, 8.5, 600.5)
    assert (o.CA50_adm, o.IMEP_adm) == (8.5, 600.5)
    assert d.step(7.0, 560.0, math.nan, 600.5).CA50_adm == 8.5


@pytest.mark.parametrize("new", [(9.0, 600.0), (8.0, 650.0)], ids=["CA50-step", "IMEP-step"])
def test_a_step_of_one_target_alone_is_eq_7_with_the_old_target_as_H_k(new):
    """With preview on, the DSMC's command at a step of CA50 (or IMEP) alone is Eq. 7 with H(k) = y_d(k),
    the target before the step (_trajectory mutants: the constant-target shortcut taken at a step)."""
    c, d = _dsmc(preview=1)
    for _ in range(3):
        c.step(7.5, 590.0, 8.0, 600.0, [8.0], [600.0])
    o = c.step(7.8, 595.0, *new, [new[0]], [new[1]])
    u = SYN.u0 + d.u_eq_dev(c.kf.x_post, np.array([8.0, 600.0]) - SYN.y0, np.array(new) - SYN.y0)
    np.testing.assert_allclose([o.SOI, o.FQ], u, rtol=0, atol=1e-9)
    flat = SYN.u0 + d.u_eq_dev(c.kf.x_post, np.array(new) - SYN.y0)
    assert np.abs(u - flat).max() > 0.5


def _dsmc(**kw):
    from fmu_controller.dsmc import DSMC
    c = CycleController(SYN, ControllerSettings(law="dsmc", **kw))
    return c, DSMC(SYN, np.diag([-0.5, -0.5]), [20.0, 15.0], [60.0, 24.0])


def test_a_shifted_plan_reports_the_admissible_reference_of_its_plan_at_the_commands_cycle():
    """Preview on, the target ahead differs from the command's: the shifted previous plan reports the
    admissible reference as the solve that made the plan did (y~ moved to the command's cycle), not y~
    of cycle k+N (_fallback mutant: the shifted plan treated as a DSMC command)."""
    c = CycleController(SYN, ControllerSettings(N=3, preview=2))
    for _ in range(4):
        ok = c.step(7.5, 590.0, 8.0, 600.0, [9.0, 9.0], [650.0, 650.0])
    assert ok.status == 0 and (ok.CA50_adm, ok.IMEP_adm) == pytest.approx((8.0, 600.0), abs=1e-6)
    c.kf.x_prior[:] = [0.0, 50000.0, 0.0, 0.0]
    o = c.step(7.5, 590.0, 8.0, 600.0, [9.0, 9.0], [650.0, 650.0])
    assert o.status == 4
    assert (o.CA50_adm, o.IMEP_adm) == pytest.approx((ok.CA50_adm, ok.IMEP_adm), abs=1e-9)


def test_the_dsmc_fallback_aims_at_the_last_admissible_reference_not_the_target():
    """Target (6 CAD, 1100 kPa) is not admissible: after the plan runs out the fallback DSMC goes for
    the PSSC's last y~, and reports it (_fallback mutant: always the target)."""
    c = CycleController(SYN, ControllerSettings(N=2))
    for _ in range(3):
        first = c.step(7.0, 560.0, 6.0, 1100.0)
    assert first.IMEP_adm < 1000.0
    for _ in range(2):
        c.kf.x_prior[:] = [0.0, 50000.0, 0.0, 0.0]
        o = c.step(7.0, 560.0, 6.0, 1100.0)
    assert o.status & 8
    _, d = _dsmc()
    u, _ = d.control(c.kf.x_post + SYN.x0, (first.CA50_adm, first.IMEP_adm))
    np.testing.assert_allclose([o.SOI, o.FQ], u, atol=1e-9)
    assert (o.CA50_adm, o.IMEP_adm) == pytest.approx((first.CA50_adm, first.IMEP_adm), abs=1e-12)


@pytest.mark.parametrize("ahead", [((9.0, 9.0), (600.0, 600.0)), ((8.0, 8.0), (650.0, 650.0))],
                         ids=["CA50-ahead", "IMEP-ahead"])
def test_a_previewed_step_of_one_target_alone_reaches_the_plan(ahead):
    """Constant target now, a step of CA50 (or IMEP) alone previewed: the PSSC plan's later moves follow
    the previewed targets (_trajectory mutants: the constant-target shortcut taken when the preview differs)."""
    flat, prev = (CycleController(SYN, ControllerSettings(N=3, preview=2)) for _ in range(2))
    for _ in range(3):
        a = flat.step(7.5, 590.0, 8.0, 600.0, [8.0, 8.0], [600.0, 600.0])
        b = prev.step(7.5, 590.0, 8.0, 600.0, *ahead)
        assert np.abs(prev.plan[1:] - flat.plan[1:]).max() > 0.1
        assert b.status == a.status == 0


def test_a_rejected_preview_target_holds_the_one_before_with_status_2():
    """NaN, implausible or non-numeric preview values are rejected one by one (status bit 2, their
    indices in the message) and the target before them is held; a missing one is held silently;
    values beyond ``preview`` and, for the DSMC, all previews are not looked at (_trajectory mutants)."""
    s = ControllerSettings(N=4, preview=3)
    c, held, short = (CycleController(SYN, s) for _ in range(3))
    for _ in range(2):
        o = c.step(7.5, 590.0, 8.0, 600.0, [9.0, math.nan, 10.0], [650.0, 650.0, 1e7])
        h = held.step(7.5, 590.0, 8.0, 600.0, [9.0, 9.0, 9.0], [650.0, 650.0, 650.0])
        assert o.status == Status.REF_REJECTED and h.status == 0
        assert o.message == "preview target(s) [2, 3] rejected: previous target held"
        assert vals(o)[:6] == vals(h)[:6]
        np.testing.assert_array_equal(c.plan, held.plan)
        s_ = short.step(7.5, 590.0, 8.0, 600.0, [9.0], [650.0])
        assert s_.status == 0 and s_.message == "" and vals(s_) == vals(h)
    o = c.step(7.5, 590.0, 8.0, 600.0, [9.0, "x", 9.0], [650.0, 650.0, 650.0])
    assert o.status == Status.REF_REJECTED and o.message == "preview target(s) [2] rejected: previous target held"
    o = c.step(math.nan, 590.0, math.nan, 600.0, [9.0, 9.0, 9.0], [650.0, math.inf, 650.0])
    assert o.message == ("reference rejected (CA50_ref=nan, IMEP_ref=600.0): last valid held; preview target(s) "
                         "[2] rejected: previous target held; measurement rejected (CA50=nan, IMEP=590.0): "
                         "filter update skipped")
    one = CycleController(SYN, ControllerSettings(N=4, preview=1))
    assert one.step(7.5, 590.0, 8.0, 600.0, [9.0, math.nan], [650.0, math.nan]).status == 0
    d = CycleController(SYN, ControllerSettings(law="dsmc", preview=3))
    assert d.step(7.5, 590.0, 8.0, 600.0, [math.nan] * 3, [math.nan] * 3).status == 0


@pytest.mark.parametrize("law", ["pssc", "dsmc"])
def test_solve_time_is_part_of_the_step_time(law):
    """0 <= solve_time <= step_time on every path; 0 where nothing was solved (estimate reset, internal
    error)."""
    c = CycleController(SYN, ControllerSettings(law=law))
    for step in [(7.0, 560.0, 8.0, 600.0), (math.nan, 560.0, 6.0, 1100.0), (7.0, 560.0, math.nan, 600.0)]:
        o = c.step(*step)
        assert 0.0 < o.solve_time <= o.step_time < 1.0, o
    c.kf.x_prior[0] = math.nan
    o = c.step(7.0, 560.0, 8.0, 600.0)
    assert o.status == Status.ESTIMATE_RESET and o.solve_time == 0.0 and 0.0 < o.step_time < 1.0
    c._fast, c.pssc, c.dsmc = False, None, None
    o = c.step(7.0, 560.0, 8.0, 600.0)
    assert o.status == Status.INTERNAL_ERROR and o.solve_time == 0.0 and 0.0 < o.step_time < 1.0


def test_a_restored_diverged_estimate_publishes_the_operating_point_estimate():
    """The filter's restored posterior may have diverged (a state is restored as it was saved): the
    published T_soc/P_soc estimates are then the operating point's, finite (_output mutants)."""
    c = CycleController(SYN, ControllerSettings(law="dsmc"))
    state = c.get_state()
    for t, p in ((math.nan, 10.0), (5.0, math.inf)):
        c.set_state({**state, "kf": {**state["kf"], "x_post": [0.0, t, p, 0.0]}})
        o = c.initial_output()
        assert (o.T_soc_est, o.P_soc_est) == (900.0 if t != t else 905.0, 2500.0 if p == math.inf else 2510.0)
        assert (o.SOI, o.FQ, o.CA50_adm, o.IMEP_adm) == (40.0, 18.0, 7.0, 560.0)


@pytest.mark.parametrize("N,offset_free", [(1, True), (2, False), (3, True)])
def test_the_previewed_law_is_the_pssc_solved_along_the_projected_trajectory(N, offset_free):
    """Preview (pssc.py "Preview"): each target y_d(k) .. y_d(k+N) replaced by its admissible steady
    output (model terms, prior disturbance estimate), the QP solved for x(k|k) towards y_d(k+N) with the
    differences as delta, y~ reported at the command's cycle (+ d): as an independent PSSC does it."""
    s = ControllerSettings(N=N, preview=2, offset_free=offset_free, move_weight_SOI=0.2, track_weight_IMEP=0.01)
    c = CycleController(SYN, s)
    ref = independent_pssc(SYN, s)
    T = [(8.0, 600.0)] * 3 + [(9.0, 650.0)] * 2 + [(6.0, 1100.0)] * 3 + [(12.0, 300.0)] * 2 + [(8.0, 600.0)] * 6
    x = np.zeros(4)
    y_dk = None
    seen_delta = 0
    for k in range(len(T) - 3):
        y = SYN.C @ x + SYN.y0 + [0.5, 10.0]
        traj = np.array([T[k + 1] if y_dk is None else y_dk] + [T[k + 1 + i] for i in range(N)])
        d_prior = c.kf.x_prior[4:].copy() if offset_free else np.zeros(2)
        u_prev = c._u_last.copy()
        o = c.step(*y, *T[k + 1], [T[k + 2][0], T[k + 3][0]], [T[k + 2][1], T[k + 3][1]])
        adm = np.array([ref.admissible_target(t - SYN.y0 - d_prior) for t in traj])
        delta = (adm[:N] - adm[N]).ravel()
        d_post = c.kf.x_post[4:] if offset_free else np.zeros(2)
        r = ref.solve(c.kf.x_post[:4], traj[N] - SYN.y0 - d_post, delta=delta if delta.any() else None,
                      u_prev=u_prev)
        assert r.ok and o.status == 0
        np.testing.assert_allclose([o.SOI, o.FQ], r.u + SYN.u0, atol=1e-6)
        shift = delta[2:4] if N > 1 else 0.0
        np.testing.assert_allclose([o.CA50_adm, o.IMEP_adm], r.y_tilde + shift + d_post + SYN.y0, atol=1e-6)
        seen_delta += bool(delta.any())
        y_dk = T[k + 1]
        x = SYN.A @ x + SYN.B @ (np.array([o.SOI, o.FQ]) - SYN.u0)
    assert seen_delta >= 4


def test_a_fallback_adds_its_bit_and_message_to_the_others():
    c = CycleController(SYN, ControllerSettings(N=2))
    c.step(7.0, 560.0, 8.0, 600.0)
    for bits, tail in ((Status.FALLBACK_SHIFTED, "shifted previous plan, move 1"),
                       (Status.FALLBACK_DSMC | Status.SATURATED, "saturated DSMC")):
        c.kf.x_prior[:] = [0.0, 50000.0, 0.0, 0.0]
        o = c.step(7.0, 560.0, math.nan, 600.0)
        assert o.status == Status.REF_REJECTED | bits
        assert o.message == ("reference rejected (CA50_ref=nan, IMEP_ref=600.0): last valid held; "
                             "PSSC failed (DAQP: infeasible); " + tail)


def test_a_command_exactly_on_the_bound_is_not_saturated():
    """SATURATED means clipped: a DSMC command that lands exactly on SOI_max/FQ_min is returned as it
    is, status 0 (step mutants: v < lo -> v <= lo, v > hi -> v >= hi)."""
    found = 0
    for k in range(40):
        target = (8.0 + 0.037 * k, 600.0 + 3.1 * k)
        c = CycleController(SYN, law="dsmc")
        c.step(7.2, 566.0, *target)
        u = c._u_last.copy()                        # the unclipped command (deviation)
        hi, lo = 40.0 + u[0], 18.0 + u[1]
        if hi - 40.0 != u[0] or lo - 18.0 != u[1]:
            continue                                # the bound would not be the command exactly
        e = CycleController(SYN, ControllerSettings(law="dsmc", SOI_max=hi, FQ_min=lo))
        o = e.step(7.2, 566.0, *target)
        assert (o.SOI, o.FQ) == (hi, lo) and o.status == 0, o
        found += 1
    assert found >= 1


def test_reg_and_solver_options_reach_the_solver():
    """``reg`` is the QP's regularisation (a large one pulls y~ visibly) and ``solver_options`` go to
    the backend (Clarabel with max_iter = 1 fails: DSMC fallback naming it) (__init__ mutants: the
    keyword dropped, so the PSSC's default is used)."""
    s = ControllerSettings(N=2, reg=0.05)
    c, plain = CycleController(SYN, s), CycleController(SYN, ControllerSettings(N=2))
    ref = independent_pssc(SYN, s)
    o = c.step(7.0, 560.0, 6.0, 1100.0)
    r = ref.solve(c.kf.x_post, np.array([6.0, 1100.0]) - SYN.y0)
    np.testing.assert_allclose([o.SOI, o.FQ, o.CA50_adm, o.IMEP_adm], [*(r.u + SYN.u0), *(r.y_tilde + SYN.y0)],
                               atol=1e-9)
    p = plain.step(7.0, 560.0, 6.0, 1100.0)
    assert abs(p.IMEP_adm - o.IMEP_adm) > 1.0
    c = CycleController(SYN, ControllerSettings(N=2, objective="socp", solver="clarabel",
                                                solver_options={"max_iter": 1}))
    o = c.step(7.0, 560.0, 8.0, 600.0)
    assert o.status == 8 and o.message == "PSSC failed (clarabel: MaxIterations); saturated DSMC"


def test_preview_targets_on_the_plausibility_bounds_are_accepted():
    """The preview's plausibility window is closed like the reference's (_trajectory mutants: <= -> <)."""
    s = ControllerSettings(N=2, preview=1, ref_CA50_range=(1.0, 11.0), ref_IMEP_range=(510.0, 690.0))
    c = CycleController(SYN, s)
    for ca, im, ok in ((1.0, 510.0, True), (11.0, 690.0, True), (0.99, 600.0, False), (11.01, 600.0, False),
                       (8.0, 509.0, False), (8.0, 691.0, False)):
        o = c.step(7.5, 590.0, 8.0, 600.0, [ca], [im])
        assert (o.status == Status.REF_REJECTED) != ok and (o.status in (0, 2)), (ca, im, o)


@pytest.mark.parametrize("law", ["pssc", "dsmc"])
def test_reset_forgets_the_plan_and_the_fallback_position(law):
    """After reset() the saved state is a fresh controller's (solver warm start aside)."""
    c = CycleController(SYN, ControllerSettings(law=law, N=3))
    c.step(7.0, 560.0, 6.0, 1100.0)
    if law == "pssc":
        c.kf.x_prior[:] = [0.0, 50000.0, 0.0, 0.0]
        assert c.step(7.0, 560.0, 6.0, 1100.0).status == Status.FALLBACK_SHIFTED
    c.reset()
    fresh = CycleController(SYN, ControllerSettings(law=law, N=3)).get_state()
    got = c.get_state()
    assert {k: v for k, v in got.items() if k != "pssc"} == {k: v for k, v in fresh.items() if k != "pssc"}
    assert (got["plan"], got["plan_pos"], got["y_adm_dev"], got["cycle"]) == (None, 0, None, 0)
    assert (got["u_last"], got["ref_last"], got["kf"]["x_post"]) == ([0.0, 0.0], [7.0, 560.0], [0.0] * 4)


def test_the_estimate_reset_message_adds_to_the_rejections():
    """Bit 32's message follows the rejections of the same step (step mutant: msg = ... replaced it)."""
    c = CycleController(SYN, ControllerSettings(law="dsmc"))
    c.step(7.0, 560.0, 8.0, 600.0)
    c.kf.x_prior[1] = math.nan
    o = c.step(math.nan, 560.0, 8.0, math.inf)
    assert o.status == Status.MEAS_REJECTED | Status.REF_REJECTED | Status.ESTIMATE_RESET
    assert o.message == ("reference rejected (CA50_ref=8.0, IMEP_ref=inf): last valid held; measurement rejected "
                         "(CA50=nan, IMEP=560.0): filter update skipped; state estimate non-finite: filter reset, "
                         "command held")


def test_the_internal_error_message_adds_to_the_rejections():
    """Bit 64's message follows the rejections of the same step (step mutant: msg = ... replaced it)."""
    c = CycleController(SYN, ControllerSettings(law="dsmc"))
    c.step(7.0, 560.0, 8.0, 600.0)
    c.dsmc, c._fast = None, False
    o = c.step(math.nan, 560.0, 8.0, 600.0)
    assert o.status == Status.MEAS_REJECTED | Status.INTERNAL_ERROR
    assert o.message == ("measurement rejected (CA50=nan, IMEP=560.0): filter update skipped; internal error "
                         "AttributeError: 'NoneType' object has no attribute '_vectors'; command held")


def test_a_model_process_std_that_is_not_a_sequence_is_refused_naming_it():
    """The model's own process_std (JSON key) is checked like the setting (__init__ mutants: its name)."""
    from test_controller_cycle import three_state_model
    with pytest.raises(ValueError, match=r"^process_std must be a sequence of numbers, got 5\.0$"):
        CycleController(three_state_model({"process_std": 5.0}), law="dsmc")


def test_a_non_finite_admissible_reference_is_published_as_the_last_reference():
    """CA50_adm and IMEP_adm are finite whatever the law returns: one non-finite admissible output
    (either of the two) publishes both of the last finite reference (_output mutants: `and` -> `or`,
    the replacement dropped)."""
    import time

    c = CycleController(SYN, ControllerSettings(delay_cycles=1))
    c.step(7.0, 560.0, 8.0, 600.0)
    last = (float(c._ref_last[c._iy_ca50]), float(c._ref_last[c._iy_imep]))
    for bad in (math.nan, math.inf):
        for i in (c._iy_ca50, c._iy_imep):
            y_adm_dev = np.zeros(2)
            y_adm_dev[i] = bad
            o = c._output(np.zeros(2), y_adm_dev, 0, "", 0.0, time.perf_counter())
            assert (o.CA50_adm, o.IMEP_adm) == last, (bad, i)
    o = c._output(np.zeros(2), np.zeros(2), 0, "", 0.0, time.perf_counter())
    assert (o.CA50_adm, o.IMEP_adm) == (float(c._y0[c._iy_ca50]), float(c._y0[c._iy_imep]))


@pytest.mark.parametrize("value", ["yes", 1, None])
def test_steady_map_must_be_a_boolean(value):
    """steady_map is true or false; anything else is refused naming the setting and the value."""
    with pytest.raises(ValueError, match=rf"^steady_map must be true or false, got steady_map={value!r}$"):
        ControllerSettings(steady_map=value).validate()
