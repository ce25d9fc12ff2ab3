"""CycleController (controller.py) as specified by its docstrings: settings validation with its exact
messages, the mapping of named/positional/permuted model variables, the law and filter it builds,
status bits and messages of each path of step(), clipping, the loop-delay prediction, state save and
restore, reset and the initial output.  FMI-free and fast (the mutation selection runs it first)."""
import dataclasses
import json
import math
import re

import numpy as np
import pytest

from fmu_controller.controller import (MAX_DELAY_CYCLES, MAX_PREVIEW, ControllerSettings, CycleController,
                                       PHYSICAL_PROCESS_STD, Status, operating_point_output, process_covariance)
from fmu_controller.dsmc import DSMC
from fmu_controller.kalman import KalmanFilter
from fmu_controller.linear_model import LinearModel, synthetic_rcci_model
from fmu_controller.pssc import PSSC
from fmu_controller.sliding import SlidingDesign
from fmu_controller.terminal_set import box_rows, tracking_invariant_set

SYN = synthetic_rcci_model()
FIELDS = ("SOI", "FQ", "CA50_adm", "IMEP_adm", "T_soc_est", "P_soc_est", "status")


def vals(o):
    return tuple(getattr(o, f) for f in FIELDS)


def exact(msg):
    return "^" + re.escape(msg) + "$"


def model_from(m, perm_x=None, perm_u=None, perm_y=None, names=True, meta=None):
    """The synthetic model with states/inputs/outputs reordered (or named positionally)."""
    px = list(range(m.n)) if perm_x is None else perm_x
    pu = list(range(m.m)) if perm_u is None else perm_u
    py = list(range(m.p)) if perm_y is None else perm_y
    A = m.A[np.ix_(px, px)]
    B = m.B[np.ix_(px, pu)]
    C = m.C[np.ix_(py, px)]
    st = [m.states[i] for i in px] if names else [f"x{i}" for i in range(m.n)]
    ins = [m.inputs[i] for i in pu] if names else [f"u{i}" for i in range(m.m)]
    outs = [m.outputs[i] for i in py] if names else [f"y{i}" for i in range(m.p)]
    return LinearModel(A=A, B=B, C=C, x0=m.x0[px], u0=m.u0[pu], states=st, inputs=ins, outputs=outs,
                       units={}, meta=dict(meta or {}))


def run(ctrl, steps):
    return [vals(ctrl.step(*s)) for s in steps]


# a target sequence with steps, an inadmissible target and a rejected measurement
STEPS = [(7.0, 560.0, 8.0, 600.0)] * 4 + [(7.5, 590.0, 9.0, 650.0)] * 4 + [(8.8, 640.0, 6.0, 900.0)] * 3 \
    + [(math.nan, 700.0, 6.0, 900.0), (8.0, 700.0, 8.0, 600.0), (8.1, 610.0, 8.0, 600.0)]


# ------------------------------------------------------------------ settings
@pytest.mark.parametrize("kw", [
    {}, dict(N=1), dict(N=np.int64(2)), dict(delay_cycles=1), dict(delay_cycles=MAX_DELAY_CYCLES),
    dict(delay_cycles=np.int32(3)), dict(preview=0), dict(preview=MAX_PREVIEW), dict(preview=np.int64(2)),
    dict(beta_CA50=0.999, beta_IMEP=-0.999), dict(beta_CA50=0.0), dict(lam=1e-6), dict(lam=0.999999),
    dict(xi_weight_CA50=1e-9, offset_weight_IMEP=0.5, meas_std_CA50=0.5, dist_std_IMEP=0.5),
    dict(track_weight_CA50=0.0, move_weight_FQ=0.0, reg=0.0),
    dict(track_weight_IMEP=0.5, move_weight_SOI=0.5, reg=0.5),
    dict(process_std=(0.0, 0.0, 0.0, 0.0)), dict(process_std=[0.5, 0.5]), dict(solver="x"),
    dict(kf_mode="time_varying", objective="socp", law="dsmc"), dict(SOI_min=-1.0, SOI_max=-0.5),
    dict(meas_CA50_range=[0, 1], ref_IMEP_range=(-1e9, 1e9)), dict(CA50_min="1", IMEP_max=np.float32(900)),
])
def test_settings_at_their_limits_are_accepted(kw):
    ControllerSettings(**kw).validate()


BAD_SETTINGS = [
    (dict(law="mpc"), "law must be 'pssc' or 'dsmc', got 'mpc'"),
    (dict(N=0), "N must be an integer >= 1, got N=0"),
    (dict(N=True), "N must be an integer >= 1, got N=True"),
    (dict(N=2.0), "N must be an integer >= 1, got N=2.0"),
    (dict(delay_cycles=0), f"delay_cycles must be an integer from 1 to {MAX_DELAY_CYCLES}, got delay_cycles=0"),
    (dict(delay_cycles=11), "delay_cycles must be an integer from 1 to 10, got delay_cycles=11"),
    (dict(delay_cycles=True), "delay_cycles must be an integer from 1 to 10, got delay_cycles=True"),
    (dict(delay_cycles=2.0), "delay_cycles must be an integer from 1 to 10, got delay_cycles=2.0"),
    (dict(preview=-1), f"preview must be an integer from 0 to {MAX_PREVIEW}, got preview=-1"),
    (dict(preview=11), "preview must be an integer from 0 to 10, got preview=11"),
    (dict(preview=False), "preview must be an integer from 0 to 10, got preview=False"),
    (dict(preview=1.0), "preview must be an integer from 0 to 10, got preview=1.0"),
    (dict(beta_CA50=None), "beta_CA50 must be a number, got beta_CA50=None"),
    (dict(reg="abc"), "reg must be a number, got reg='abc'"),
    (dict(dist_std_IMEP=[1.0]), "dist_std_IMEP must be a number, got dist_std_IMEP=[1.0]"),
    (dict(lam=math.nan), "lam must be finite, got lam=nan"),
    (dict(move_weight_FQ=-math.inf), "move_weight_FQ must be finite, got move_weight_FQ=-inf"),
    (dict(beta_CA50=1.0), "beta_CA50 must be inside the unit circle (|beta_CA50| < 1), got beta_CA50=1.0"),
    (dict(beta_IMEP=-1), "beta_IMEP must be inside the unit circle (|beta_IMEP| < 1), got beta_IMEP=-1.0"),
    (dict(SOI_min=60.0), "SOI_min must be < SOI_max, got SOI_min=60.0, SOI_max=60.0"),
    (dict(FQ_max=15.0), "FQ_min must be < FQ_max, got FQ_min=15.0, FQ_max=15.0"),
    (dict(CA50_min=30.0), "CA50_min must be < CA50_max, got CA50_min=30.0, CA50_max=25.0"),
    (dict(IMEP_max=100.0), "IMEP_min must be < IMEP_max, got IMEP_min=100.0, IMEP_max=100.0"),
    (dict(lam=0.0), "lam (lambda) must be in (0, 1), got lam=0.0"),
    (dict(lam=1.0), "lam (lambda) must be in (0, 1), got lam=1.0"),
    (dict(xi_weight_CA50=0.0), "xi_weight_CA50 must be > 0, got xi_weight_CA50=0.0"),
    (dict(xi_weight_IMEP=-1.0), "xi_weight_IMEP must be > 0, got xi_weight_IMEP=-1.0"),
    (dict(offset_weight_CA50=0.0), "offset_weight_CA50 must be > 0, got offset_weight_CA50=0.0"),
    (dict(offset_weight_IMEP=0.0), "offset_weight_IMEP must be > 0, got offset_weight_IMEP=0.0"),
    (dict(process_std_CA50=0.0), "process_std_CA50 must be > 0, got process_std_CA50=0.0"),
    (dict(process_std_IMEP=0.0), "process_std_IMEP must be > 0, got process_std_IMEP=0.0"),
    (dict(meas_std_CA50=0.0), "meas_std_CA50 must be > 0, got meas_std_CA50=0.0"),
    (dict(meas_std_IMEP=0.0), "meas_std_IMEP must be > 0, got meas_std_IMEP=0.0"),
    (dict(dist_std_CA50=0.0), "dist_std_CA50 must be > 0, got dist_std_CA50=0.0"),
    (dict(dist_std_IMEP=-0.0), "dist_std_IMEP must be > 0, got dist_std_IMEP=-0.0"),
    (dict(track_weight_CA50=-0.1), "track_weight_CA50 must be >= 0, got track_weight_CA50=-0.1"),
    (dict(track_weight_IMEP=-0.1), "track_weight_IMEP must be >= 0, got track_weight_IMEP=-0.1"),
    (dict(move_weight_SOI=-0.1), "move_weight_SOI must be >= 0, got move_weight_SOI=-0.1"),
    (dict(move_weight_FQ=-1e-12), "move_weight_FQ must be >= 0, got move_weight_FQ=-1e-12"),
    (dict(reg=-1e-12), "reg must be >= 0, got reg=-1e-12"),
    (dict(objective="lp"), "objective must be 'qp' or 'socp', got objective='lp'"),
    (dict(solver=""), "solver must be a solver name, got solver=''"),
    (dict(solver=None), "solver must be a solver name, got solver=None"),
    (dict(kf_mode="ekf"), "kf_mode must be 'steady' or 'time_varying', got kf_mode='ekf'"),
    (dict(process_std=(0.0, -1.0, 0.0, 0.0)),
     "process_std must be finite and >= 0, got process_std=(0.0, -1.0, 0.0, 0.0)"),
    (dict(process_std=(0.0, math.inf)), "process_std must be finite and >= 0, got process_std=(0.0, inf)"),
    (dict(process_std=3.0), "process_std must be a sequence of numbers, got 3.0"),
    (dict(meas_CA50_range=(1.0, 1.0)),
     "meas_CA50_range must be (low, high) with low < high, got meas_CA50_range=(1.0, 1.0)"),
    (dict(meas_IMEP_range=(0.0, 1.0, 2.0)),
     "meas_IMEP_range must be (low, high) with low < high, got meas_IMEP_range=(0.0, 1.0, 2.0)"),
    (dict(ref_CA50_range=(5.0, 1.0)),
     "ref_CA50_range must be (low, high) with low < high, got ref_CA50_range=(5.0, 1.0)"),
    (dict(ref_IMEP_range=(math.nan, 1.0)),
     "ref_IMEP_range must be (low, high) with low < high, got ref_IMEP_range=(nan, 1.0)"),
    (dict(ref_IMEP_range=None), "ref_IMEP_range must be a sequence of numbers, got None"),
]


@pytest.mark.parametrize("kw,message", BAD_SETTINGS, ids=[m.split(" ")[0] + str(i) for i, (_, m) in
                                                          enumerate(BAD_SETTINGS)])
def test_each_bad_setting_is_refused_naming_it(kw, message):
    with pytest.raises(ValueError, match=exact(message)):
        ControllerSettings(**kw).validate()


def test_from_dict_alias_unknown_keys_and_the_callers_dict():
    given = {"lambda": 0.9, "N": 2, "law": "dsmc"}
    s = ControllerSettings.from_dict(given)
    assert (s.lam, s.N, s.law) == (0.9, 2, "dsmc")
    assert given == {"lambda": 0.9, "N": 2, "law": "dsmc"}          # not modified
    assert ControllerSettings.from_dict({}) == ControllerSettings()
    with pytest.raises(ValueError, match=exact("unknown controller setting(s): ['horizon', 'zeta']")):
        ControllerSettings.from_dict({"zeta": 1, "lam": 0.5, "horizon": 3})


# ------------------------------------------------------------------ construction
def test_settings_argument_forms():
    assert CycleController(SYN, law="dsmc").settings == ControllerSettings(law="dsmc")
    c = CycleController(SYN, {"law": "dsmc", "N": 3, "lambda": 0.9})
    assert isinstance(c.settings, ControllerSettings) and (c.settings.N, c.settings.lam) == (3, 0.9)
    c = CycleController(SYN, ControllerSettings(law="pssc", N=2), law="dsmc")
    assert c.settings.law == "dsmc" and c.pssc is None and c.T is None and c.settings.N == 2
    with pytest.raises(ValueError, match=exact("N must be an integer >= 1, got N=0")):
        CycleController(SYN, ControllerSettings(N=0), law="dsmc")
    with pytest.raises(ValueError, match=exact("law must be 'pssc' or 'dsmc', got 'pid'")):
        CycleController(SYN, law="pid")


def test_model_shapes_and_names_are_checked():
    m3 = LinearModel(A=SYN.A, B=SYN.B, C=np.vstack([SYN.C, [0, 1.0, 0, 0]]), x0=SYN.x0, u0=SYN.u0,
                     states=SYN.states, inputs=SYN.inputs, outputs=["CA50", "IMEP", "T"], units={})
    with pytest.raises(ValueError, match=exact("the controller needs as many outputs as inputs, model has 3 "
                                               "outputs, 2 inputs")):
        CycleController(m3, law="dsmc")
    bad = "model outputs must contain CA50 and IMEP, inputs SOI and FQ (or be positional)"
    for outputs, inputs in ((["y", "CA50"], ["SOI", "FQ"]), (["IMEP", "y"], ["SOI", "FQ"]),
                            (["CA50", "IMEP"], ["u", "SOI"]), (["CA50", "IMEP"], ["FQ", "u"])):
        m = model_from(SYN)
        m.outputs, m.inputs = outputs, inputs
        with pytest.raises(ValueError, match=exact(bad)):
            CycleController(m, law="dsmc")


@pytest.mark.parametrize("law", ["pssc", "dsmc"])
def test_positional_and_permuted_models_give_the_same_commands(law):
    """Variables are found by name (CA50, IMEP; SOI, FQ; T_soc, P_soc), else by position: a model with
    its states, inputs and outputs reordered, or named positionally, controls the same."""
    s = ControllerSettings(law=law, N=3, offset_free=True)
    ref = run(CycleController(SYN, s), STEPS)
    px = [2, 3, 0, 1]
    perm = model_from(SYN, px, [1, 0], [1, 0])
    got = run(CycleController(perm, replace_std(s, px)), STEPS)
    np.testing.assert_allclose(np.array(got), np.array(ref), rtol=1e-9, atol=1e-7)
    pos = run(CycleController(model_from(SYN, names=False), s), STEPS)
    pos_ref = np.array(ref)
    pos_ref[:, 4:6] = np.nan                         # no state named T_soc/P_soc: no estimate
    np.testing.assert_allclose(np.array(pos), pos_ref, rtol=0, atol=1e-12)
    o = operating_point_output(model_from(SYN, names=False), s)
    assert (o.SOI, o.FQ, o.CA50_adm, o.IMEP_adm) == (40.0, 18.0, 7.0, 560.0)
    assert math.isnan(o.T_soc_est) and math.isnan(o.P_soc_est)


def replace_std(s, px):
    from dataclasses import replace
    return replace(s, process_std=tuple(PHYSICAL_PROCESS_STD[i] for i in px))


def three_state_model(meta):
    keep = [0, 1, 3]                                 # no P_soc state
    return model_from(SYN, keep, meta=meta)


def test_a_model_with_other_states_brings_its_process_std():
    m = three_state_model({"process_std": [0.0, 5.0, 0.0]})
    c = CycleController(m, law="dsmc")
    np.testing.assert_array_equal(c.kf.Q, np.diag([0.0, 5.0, 0.0]) ** 2 + m.C.T @ np.diag([0.25, 25.0]) @ m.C)
    o = c.initial_output()
    assert o.T_soc_est == 900.0 and math.isnan(o.P_soc_est)
    o = c.step(7.5, 570.0, 8.0, 600.0)
    assert math.isfinite(o.T_soc_est) and o.T_soc_est != 900.0 and math.isnan(o.P_soc_est)
    assert math.isnan(operating_point_output(m, c.settings).P_soc_est)
    c2 = CycleController(m, ControllerSettings(law="dsmc", process_std=(1.0, 2.0, 3.0)))
    np.testing.assert_array_equal(np.diag(c2.kf.Q - m.C.T @ np.diag([0.25, 25.0]) @ m.C), [1.0, 4.0, 9.0])
    with pytest.raises(ValueError, match=exact("the model's states ['CA50', 'T_soc', 'IMEP'] are not ['CA50', "
                                               "'T_soc', 'P_soc', 'IMEP'] and it carries no process_std: give "
                                               "process_std (one value per state)")):
        CycleController(three_state_model({}), law="dsmc")
    with pytest.raises(ValueError, match=exact("process_std needs 3 values (one per state ['CA50', 'T_soc', "
                                               "'IMEP']), got (0.0, 5.0, 20.0, 0.0)")):
        CycleController(m, ControllerSettings(law="dsmc", process_std=(0.0, 5.0, 20.0, 0.0)))


def test_a_four_state_model_of_other_states_gets_its_own_process_std_not_the_physical_defaults():
    """An ARX model with na = 1, nb = 2 has four states, [CA50, IMEP, SOI(k-1), FQ(k-1)]: the physical
    defaults (0, 5 K, 20 kPa, 0) by position would be IMEP's and SOI's noise."""
    arx = LinearModel(A=np.diag([0.5, 0.5, 0.0, 0.0]), B=np.array([[-0.3, 0.1], [2.0, 25.0], [1.0, 0.0], [0.0, 1.0]]),
                      C=np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0]]), x0=np.array([12.0, 800.0, 25.0, 30.0]),
                      u0=np.array([25.0, 30.0]), states=["CA50", "IMEP", "SOI[k-1]", "FQ[k-1]"],
                      inputs=["SOI", "FQ"], outputs=["CA50", "IMEP"], meta={"process_std": [0.5, 5.0, 1e-3, 1e-3]})
    c = CycleController(arx, law="dsmc")
    np.testing.assert_allclose(np.diag(c.kf.Q), [0.5, 50.0, 1e-6, 1e-6])
    with pytest.raises(ValueError, match="are not .* and it carries no process_std"):
        CycleController(dataclasses.replace(arx, meta={}), law="dsmc")


def test_process_covariance_is_state_noise_plus_output_noise_through_C():
    C = np.array([[1.0, 0, 0], [0, 0, 2.0]])
    Q = process_covariance(C, [1, 2, 3], [4, 5])
    np.testing.assert_array_equal(Q, np.diag([1.0 + 16, 4, 9 + 4 * 25]))


@pytest.mark.parametrize("offset_free,mode", [(False, "steady"), (True, "time_varying")])
def test_the_filter_is_built_from_the_noise_settings(offset_free, mode):
    s = ControllerSettings(law="dsmc", process_std=(0.1, 2.0, 3.0, 0.4), process_std_CA50=0.3,
                           process_std_IMEP=4.0, meas_std_CA50=0.7, meas_std_IMEP=6.0, dist_std_CA50=0.2,
                           dist_std_IMEP=3.0, offset_free=offset_free, kf_mode=mode)
    c = CycleController(SYN, s)
    kf = KalmanFilter(SYN.A, SYN.B, SYN.C, Q=np.diag([0.1, 2.0, 3.0, 0.4]) ** 2 + np.diag([0.09, 0, 0, 16.0]),
                      R=np.array([0.49, 36.0]), offset_free=offset_free, Qd=np.array([0.04, 9.0]), mode=mode)
    for a in ("Q", "R", "A", "B", "C", "M_steady", "P_steady"):
        np.testing.assert_allclose(getattr(c.kf, a), getattr(kf, a), rtol=1e-12, atol=1e-12, err_msg=a)
    assert (c.kf.offset_free, c.kf.mode, c.kf.na) == (offset_free, mode, 6 if offset_free else 4)
    assert c.fused == (mode == "steady")


def independent_pssc(model, s):
    """The PSSC of settings ``s``, built from the library's pieces without the controller."""
    y0 = model.y0
    beta = np.diag([s.beta_CA50, s.beta_IMEP])
    design = SlidingDesign(model.A, model.B, model.C, beta)
    u_lo = np.array([s.SOI_min, s.FQ_min]) - model.u0
    u_hi = np.array([s.SOI_max, s.FQ_max]) - model.u0
    y_lo = np.array([s.CA50_min, s.IMEP_min]) - y0
    y_hi = np.array([s.CA50_max, s.IMEP_max]) - y0
    Fx, fx = box_rows(y_lo, y_hi, model.C)
    Fu, fu = box_rows(u_lo, u_hi)
    T = tracking_invariant_set(design, Fx, fx, Fu, fu, lam=s.lam)
    return PSSC(design, T, s.N, u_lo, u_hi, y_lo, y_hi, objective=s.objective, solver=s.solver,
                xi_weight=[s.xi_weight_CA50, s.xi_weight_IMEP], offset_weight=[s.offset_weight_CA50,
                                                                               s.offset_weight_IMEP],
                reg=s.reg, solver_options=s.solver_options, track_weight=[s.track_weight_CA50, s.track_weight_IMEP],
                move_weight=[s.move_weight_SOI, s.move_weight_FQ])


@pytest.mark.parametrize("extra", [dict(), dict(objective="socp", solver="clarabel", solver_options={"max_iter": 80})])
def test_the_law_is_the_pssc_of_the_settings(extra):
    """Each step's command and admissible reference are Eq. 20 of the settings (non-default N, lambda,
    beta, bounds, weights, reg) solved for x(k|k) and the target, as an independent PSSC gives them."""
    s = ControllerSettings(N=3, lam=0.9, beta_CA50=-0.3, beta_IMEP=-0.6, SOI_min=25.0, SOI_max=55.0,
                           FQ_min=16.0, FQ_max=23.0, CA50_min=0.0, CA50_max=10.0, IMEP_min=200.0,
                           IMEP_max=1000.0, xi_weight_CA50=0.5, xi_weight_IMEP=0.2, offset_weight_CA50=2.0,
                           offset_weight_IMEP=0.05, track_weight_CA50=0.3, track_weight_IMEP=0.01,
                           move_weight_SOI=0.2, move_weight_FQ=0.5, reg=1e-6, **extra)
    c = CycleController(SYN, s)
    ref = independent_pssc(SYN, s)
    for (ca, im, ca_r, im_r) in STEPS[:10] + [(8.0, 600.0, 12.0, 640.0)] * 2:   # CA50 12 > CA50_max
        u_prev = np.array(c.get_state()["u_last"])
        o = c.step(ca, im, ca_r, im_r)
        r = ref.solve(c.kf.x_post[:SYN.n], np.array([ca_r, im_r]) - SYN.y0, u_prev=u_prev)
        assert r.ok and o.status == 0
        np.testing.assert_allclose([o.SOI, o.FQ], r.u + SYN.u0, atol=1e-6)
        np.testing.assert_allclose([o.CA50_adm, o.IMEP_adm], r.y_tilde + SYN.y0, atol=1e-6)
        np.testing.assert_allclose(c.plan, r.U + SYN.u0, atol=1e-6)
    assert o.CA50_adm <= 0.9 * 10.0 + 7.0 * 0.1 + 1e-6     # inside the lam-contracted output box
    assert c.plan.shape == (3, 2)


# ------------------------------------------------------------------ step(): status bits and messages
def test_rejections_hold_and_say_what_was_rejected():
    c = CycleController(SYN)
    twin = CycleController(SYN)
    o = c.step(7.0, 560.0, math.nan, 600.0)                  # before any valid target: the operating point
    t = twin.step(7.0, 560.0, 7.0, 560.0)
    assert o.message == "reference rejected (CA50_ref=nan, IMEP_ref=600.0): last valid held"
    assert o.status == Status.REF_REJECTED and vals(o)[:6] == vals(t)[:6]
    c.step(7.0, 560.0, 8.0, 600.0), twin.step(7.0, 560.0, 8.0, 600.0)
    o = c.step(7.1, 570.0, 8.0, None)
    t = twin.step(7.1, 570.0, 8.0, 600.0)
    assert o.message == "reference rejected (CA50_ref=8.0, IMEP_ref=None): last valid held"
    assert vals(o)[:6] == vals(t)[:6]
    o = c.step(math.inf, "x", 1e9, 600.0)
    t = twin.step(None, 570.0, 8.0, 600.0)
    assert o.status == Status.MEAS_REJECTED | Status.REF_REJECTED
    assert o.message == ("reference rejected (CA50_ref=1000000000.0, IMEP_ref=600.0): last valid held; "
                         "measurement rejected (CA50=inf, IMEP='x'): filter update skipped")
    assert t.message == "measurement rejected (CA50=None, IMEP=570.0): filter update skipped"
    assert vals(o)[:6] == vals(t)[:6] and t.status == Status.MEAS_REJECTED
    np.testing.assert_array_equal(c.kf.x_post, twin.kf.x_post)
    o = c.step(7.2, 575.0, 8.0, 600.0)
    assert o.status == 0 and o.message == ""


def test_plausibility_windows_are_closed_intervals():
    s = ControllerSettings(meas_CA50_range=(0.0, 10.0), meas_IMEP_range=(500.0, 700.0),
                           ref_CA50_range=(1.0, 11.0), ref_IMEP_range=(510.0, 690.0))
    c = CycleController(SYN, s)
    for meas, ok in (((0.0, 500.0), True), ((10.0, 700.0), True), ((-1e-9, 600.0), False),
                     ((10.000001, 600.0), False), ((5.0, 499.9), False), ((5.0, 700.1), False)):
        assert bool(c.step(*meas, 8.0, 600.0).status & Status.MEAS_REJECTED) != ok, meas
    for ref, ok in (((1.0, 510.0), True), ((11.0, 690.0), True), ((0.99, 600.0), False),
                    ((11.01, 600.0), False), ((8.0, 509.0), False), ((8.0, 691.0), False)):
        assert bool(c.step(7.0, 560.0, *ref).status & Status.REF_REJECTED) != ok, ref


def dsmc_pair(**kw):
    s = ControllerSettings(law="dsmc", **kw)
    c = CycleController(SYN, s)
    d = DSMC(SYN, np.diag([s.beta_CA50, s.beta_IMEP]), [s.SOI_min, s.FQ_min], [s.SOI_max, s.FQ_max])
    return c, d


@pytest.mark.parametrize("target,clipped", [((8.0, 600.0), ()), ((6.0, 1100.0), ("FQ",)),
                                            ((12.0, 200.0), ("FQ",)), ((30.0, 560.0), ("SOI",)),
                                            ((0.0, 500.0), ("SOI",)), ((-20.0, 560.0), ("SOI", "FQ"))])
def test_dsmc_command_is_eq_7_clipped_with_the_saturated_bit(target, clipped):
    c, d = dsmc_pair()
    for k, meas in enumerate(((7.0, 560.0), (7.3, 580.0))):
        o = c.step(*meas, *target)
        x = c.kf.x_post + SYN.x0
        u, sat = d.control(x, target)
        raw = SYN.u0 + d.u_eq_dev(x - SYN.x0, np.array(target) - SYN.y0)
        if k:                                                   # the first step's clipping is the parameter
            clipped = tuple(nm for nm, v, lo, hi in zip(("SOI", "FQ"), raw, (20, 15), (60, 24)) if not lo <= v <= hi)
        np.testing.assert_allclose([o.SOI, o.FQ], u, rtol=1e-12, atol=1e-9)
        assert o.status == (Status.SATURATED if clipped else 0) and sat == bool(clipped)
        assert (o.CA50_adm, o.IMEP_adm) == pytest.approx(target, abs=1e-9)
        for name, lo, hi in (("SOI", 20.0, 60.0), ("FQ", 15.0, 24.0)):
            v = getattr(o, name)
            assert (v in (lo, hi)) == (name in clipped), (name, v)
        np.testing.assert_allclose(c.kf.x_prior, SYN.A @ c.kf.x_post + SYN.B @ (np.array([o.SOI, o.FQ]) - SYN.u0))
    assert c.cycle == 2


def test_the_pssc_command_is_not_flagged_saturated():
    c = CycleController(SYN)
    for _ in range(6):
        o = c.step(7.0, 560.0, 6.0, 1100.0)        # inadmissible: the DSMC would saturate
        assert o.status == 0 and 15.0 <= o.FQ <= 24.0


def test_plan_is_absolute_and_starts_with_the_command():
    c = CycleController(SYN, ControllerSettings(N=4))
    assert c.plan is None
    o = c.step(7.0, 560.0, 9.0, 650.0)
    p = c.plan
    assert p.shape == (4, 2) and (p[0] == [o.SOI, o.FQ]).all()
    assert c.plan is not p and (c.plan == p).all()


def test_non_finite_estimate_message_and_the_plan_is_dropped():
    c = CycleController(SYN)
    last = c.step(7.0, 560.0, 8.0, 600.0)
    c.kf.x_prior[1] = math.nan
    o = c.step(7.0, 560.0, 8.0, 600.0)
    assert o.status == Status.ESTIMATE_RESET and o.message == "state estimate non-finite: filter reset, command held"
    assert c.plan is None and (o.SOI, o.FQ) == (last.SOI, last.FQ)
    assert (o.CA50_adm, o.IMEP_adm) == (8.0, 600.0)
    np.testing.assert_allclose(c.kf.x_prior, SYN.B @ (np.array([o.SOI, o.FQ]) - SYN.u0), atol=1e-12)
    c.kf.x_prior[1] = math.nan                    # again, with no plan: the DSMC fallback is not needed
    c.kf.x_prior[:] = [0.0, 50000.0, 0.0, 0.0]
    o = c.step(7.0, 560.0, 8.0, 600.0)
    assert o.status == Status.FALLBACK_DSMC | Status.SATURATED, o


def test_fallback_messages_name_the_move_and_the_dsmc():
    c = CycleController(SYN, ControllerSettings(N=3))
    first = c.step(7.0, 560.0, 8.0, 600.0)
    plan = c.plan.copy()
    c.kf.x_prior[:] = [0.0, 50000.0, 0.0, 0.0]
    msgs = []
    for i in (1, 2):
        o = c.step(7.0, 560.0, 8.0, 600.0)
        assert o.status == Status.FALLBACK_SHIFTED and (o.SOI, o.FQ) == tuple(plan[i])
        assert (o.CA50_adm, o.IMEP_adm) == (first.CA50_adm, first.IMEP_adm)
        msgs.append(o.message)
        c.kf.x_prior[:] = [0.0, 50000.0, 0.0, 0.0]
    assert re.fullmatch(r"PSSC failed \(.+\); shifted previous plan, move 1", msgs[0]), msgs
    assert msgs[1].endswith("; shifted previous plan, move 2")
    o = c.step(7.0, 560.0, 8.0, 600.0)
    assert o.status & Status.FALLBACK_DSMC and re.fullmatch(r"PSSC failed \(.+\); saturated DSMC", o.message), o
    assert c.plan is None
    x = c.kf.x_post + SYN.x0
    _, d = dsmc_pair()
    u, _ = d.control(x, (first.CA50_adm, first.IMEP_adm))     # towards the last admissible reference
    np.testing.assert_allclose([o.SOI, o.FQ], u, atol=1e-9)
    assert (o.CA50_adm, o.IMEP_adm) == (first.CA50_adm, first.IMEP_adm)


def test_fallback_without_any_admissible_reference_aims_at_the_target():
    c = CycleController(SYN)
    c.kf.x_prior[:] = [0.0, 50000.0, 0.0, 0.0]
    o = c.step(7.0, 560.0, 8.0, 600.0)
    _, d = dsmc_pair()
    u, _ = d.control(c.kf.x_post + SYN.x0, (8.0, 600.0))
    np.testing.assert_allclose([o.SOI, o.FQ], u, atol=1e-9)
    assert (o.CA50_adm, o.IMEP_adm) == (8.0, 600.0) and o.status == Status.FALLBACK_DSMC | Status.SATURATED


def test_internal_error_message_holds_the_command_and_keeps_the_filter_going():
    c = CycleController(SYN, ControllerSettings(law="dsmc"))
    last = c.step(7.0, 560.0, 8.0, 600.0)
    prior = c.kf.x_prior.copy()
    c.dsmc = None                                  # sabotage: the law evaluation raises
    o = c.step(7.0, 560.0, 9.0, 600.0)
    assert o.status == Status.INTERNAL_ERROR and (o.SOI, o.FQ) == (last.SOI, last.FQ)
    assert o.message == "internal error AttributeError: 'NoneType' object has no attribute 'vector'; command held"
    assert (o.CA50_adm, o.IMEP_adm) == (9.0, 600.0)          # the reference taken this step
    u = np.array([last.SOI, last.FQ]) - SYN.u0
    np.testing.assert_allclose(c.kf.x_prior, SYN.A @ prior + SYN.B @ u)   # x_post = x_prior, predicted
    c.kf.x_prior[0] = math.inf
    o = c.step(math.nan, 560.0, 9.0, 600.0)                 # non-finite prior on this path: reset first
    assert o.status == Status.INTERNAL_ERROR | Status.MEAS_REJECTED
    np.testing.assert_allclose(c.kf.x_prior, SYN.B @ u)
    assert (o.T_soc_est, o.P_soc_est) == (900.0, 2500.0)


@pytest.mark.parametrize("law", ["pssc", "dsmc"])
def test_offset_free_reports_in_measured_terms(law):
    c = CycleController(SYN, ControllerSettings(law=law, offset_free=True))
    for _ in range(60):                              # the plant reads 1 CAD and 20 kPa above the model
        x = c.kf.x_prior[:4]
        y = SYN.C @ x + SYN.y0 + [1.0, 20.0]
        o = c.step(*y, 8.0, 600.0)
    d = c.kf.x_post[4:]
    np.testing.assert_allclose(d, [1.0, 20.0], rtol=0.1)
    if law == "pssc":
        z, nU = c.pssc.last_solution, c.pssc.nU
        np.testing.assert_allclose([o.CA50_adm, o.IMEP_adm], z[nU:nU + 2] + SYN.y0 + d, atol=1e-9)
    else:
        assert (o.CA50_adm, o.IMEP_adm) == pytest.approx((8.0, 600.0), abs=1e-9)


# ------------------------------------------------------------------ initial output, reset
def test_initial_output_clips_the_operating_point_into_the_box():
    for kw, u in ((dict(SOI_min=45.0, FQ_max=17.0), (45.0, 17.0)), (dict(SOI_max=35.0, FQ_min=19.0), (35.0, 19.0)),
                  ({}, (40.0, 18.0))):
        s = ControllerSettings(law="dsmc", **kw)
        c = CycleController(SYN, s)
        o = c.initial_output()
        assert (o.SOI, o.FQ) == u and (o.CA50_adm, o.IMEP_adm, o.T_soc_est, o.P_soc_est) == (7.0, 560.0, 900.0, 2500.0)
        assert o.status == 0 and o.message == "initial output, no step yet" and o.solve_time == 0.0
        assert o.step_time >= 0.0
        assert operating_point_output(SYN, s) == o.__class__(*u, 7.0, 560.0, 900.0, 2500.0, 0, 0.0,
                                                              "initial output, no step yet")


@pytest.mark.parametrize("kw", [dict(), dict(law="dsmc", delay_cycles=3), dict(delay_cycles=2, preview=2)])
def test_reset_replays_like_a_fresh_controller(kw):
    s = ControllerSettings(**kw)
    c = CycleController(SYN, s)
    fresh = run(CycleController(SYN, s), STEPS)
    run(c, STEPS[::-1])
    c.reset()
    assert c.cycle == 0 and c.plan is None
    assert vals(c.initial_output()) == vals(CycleController(SYN, s).initial_output())
    again = run(c, STEPS)
    assert [v[6] for v in again] == [v[6] for v in fresh]
    np.testing.assert_allclose(np.array(again), np.array(fresh), rtol=1e-12, atol=1e-9)


# ------------------------------------------------------------------ loop delay
def loop(law, loop_delay, d, cycles=30):
    """Noise-free closed loop on the design model with ``loop_delay`` cycles from measurement to
    application (1: Gauss-Seidel; 2, 3: the command waits); returns the plant outputs."""
    c = CycleController(SYN, ControllerSettings(law=law, delay_cycles=d))
    o = c.initial_output()
    applied = [np.array([o.SOI, o.FQ])] * loop_delay
    x = np.zeros(4)
    ys = []
    for k in range(cycles):
        x = SYN.A @ x + SYN.B @ (applied.pop(0) - SYN.u0)
        y = SYN.C @ x + SYN.y0
        ys.append(y)
        yd = (8.0, 620.0) if k < 12 else (6.5, 540.0)
        o = c.step(*y, *yd)
        applied.append(np.array([o.SOI, o.FQ]))
    return np.array(ys)


@pytest.mark.parametrize("law", ["pssc", "dsmc"])
def test_delay_cycles_d_under_a_d_cycle_loop_tracks_like_one_cycle(law):
    """On the design model the prediction through the pending commands is exact: the d-cycle loop with
    delay_cycles = d gives the Gauss-Seidel trajectory, d - 1 cycles later."""
    y1 = loop(law, 1, 1)
    for d in (2, 3):
        yd = loop(law, d, d)
        np.testing.assert_allclose(yd[d - 1:], y1[:len(y1) - d + 1], atol=1e-7)
    assert np.abs(loop(law, 2, 1)[1:] - y1[:-1]).max() > 0.1     # not predicting the delay: worse


def test_the_delayed_law_acts_on_the_state_predicted_through_the_pending_commands():
    c, d = dsmc_pair(delay_cycles=3)
    o0 = c.initial_output()
    u0 = np.array([o0.SOI, o0.FQ]) - SYN.u0
    sent = []
    x_prev = np.zeros(4)
    applied_before = u0
    for meas in ((7.0, 560.0), (7.4, 575.0), (7.9, 590.0), (7.5, 610.0)):
        pend = (([u0] * 2 + sent)[-2:])
        o = c.step(*meas, 8.0, 600.0)
        x = c.kf.x_post.copy()
        # x(k+2|k) = x + dx1 + dx2: dx0 = x - x(k-1|k-1), dx_j = A dx_{j-1} + B (u_pending_j - u_before_j)
        dx = x - x_prev
        xp = x.copy()
        before = applied_before
        for u in pend:
            dx = SYN.A @ dx + SYN.B @ (u - before)
            xp += dx
            before = u
        u_exp, _ = d.control(xp + SYN.x0, (8.0, 600.0))
        np.testing.assert_allclose([o.SOI, o.FQ], u_exp, atol=1e-9)
        np.testing.assert_allclose(c.kf.x_prior, SYN.A @ x + SYN.B @ pend[0])   # predicted with the oldest
        sent.append(np.array([o.SOI, o.FQ]) - SYN.u0)
        applied_before, x_prev = pend[0], x


# ------------------------------------------------------------------ state save and restore
@pytest.mark.parametrize("kw", [dict(), dict(law="dsmc", delay_cycles=3, offset_free=True),
                                dict(delay_cycles=2, preview=2, N=3, kf_mode="time_varying")])
def test_saved_state_restores_the_following_steps_bit_for_bit(kw):
    s = ControllerSettings(**kw)
    a = CycleController(SYN, s)
    run(a, STEPS[:9])
    if a.pssc is not None:
        a.kf.x_prior[:4] = [0.0, 50000.0, 0.0, 0.0]        # infeasible: a shifted plan in progress
        assert a.step(7.0, 560.0, 8.0, 600.0).status == Status.FALLBACK_SHIFTED
    state = json.loads(json.dumps(a.get_state()))
    b = CycleController(SYN, s)
    b.set_state(state)
    assert b.get_state() == state and b.cycle == a.cycle == state["cycle"] == len(STEPS[:9]) + (a.pssc is not None)
    tail = STEPS[9:] + [(7.0, 560.0, 8.0, 600.0, (8.5,), (650.0,))] * 2
    assert run(a, tail) == run(b, tail)
    assert a.get_state() == b.get_state()


def test_a_state_that_does_not_fit_is_refused_and_changes_nothing():
    a = CycleController(SYN, ControllerSettings(delay_cycles=2))
    run(a, STEPS[:3])
    good = a.get_state()
    b = CycleController(SYN, ControllerSettings(delay_cycles=2))
    b.step(7.0, 560.0, 9.0, 650.0)
    before = b.get_state()
    cases = [
        (dict(law="dsmc"), "controller state of law 'dsmc', delay_cycles 2; this controller: 'pssc', 2"),
        (dict(delay_cycles=3), "controller state of law 'pssc', delay_cycles 3; this controller: 'pssc', 2"),
        (dict(sizes=[4, 2, 6]), "controller state sizes [4, 2, 6], expected [4, 2, 4]"),
        (dict(u_last=[1.0]), "controller state u_last: shape (1,), expected (2,)"),
        (dict(ref_last=[1.0, 2.0, 3.0]), "controller state ref_last: shape (3,), expected (2,)"),
        (dict(plan=[1.0, 2.0]), "controller state plan: shape (2,), expected (N, 2)"),
        (dict(plan=[[1.0, 2.0, 3.0]]), "controller state plan: shape (1, 3), expected (N, 2)"),
        (dict(y_adm_dev=[1.0]), "controller state y_adm_dev: shape (1,), expected (2,)"),
        (dict(pending=None), "controller state: None pending commands for delay_cycles 2"),
        (dict(pending=[[0.0, 0.0]] * 2), "controller state: [[0.0, 0.0], [0.0, 0.0]] pending commands for "
                                         "delay_cycles 2"),
        (dict(pending=[[0.0]]), "controller state pending: shape (1,), expected (2,)"),
        (dict(u_applied=[0.0, 0.0, 0.0]), "controller state u_applied: shape (3,), expected (2,)"),
        (dict(x_prev=[0.0]), "controller state x_prev: shape (1,), expected (4,)"),
        (dict(pssc=None), "controller state: solver warm start does not match the law"),
    ]
    for change, message in cases:
        with pytest.raises(ValueError, match=exact(message)):
            b.set_state({**good, **change})
        assert b.get_state() == before, change
    with pytest.raises(ValueError):
        b.set_state({**good, "kf": {**good["kf"], "x_prior": [0.0]}})
    assert b.get_state() == before
    d1 = CycleController(SYN, law="dsmc")
    with pytest.raises(ValueError, match=exact("controller state: solver warm start does not match the law")):
        d1.set_state({**d1.get_state(), "pssc": good["pssc"]})
    with pytest.raises(ValueError, match=exact("controller state: [[0.0, 0.0]] pending commands for "
                                               "delay_cycles 1")):
        d1.set_state({**d1.get_state(), "pending": [[0.0, 0.0]], "delay_cycles": 1})
    b.set_state(good)
    assert b.get_state() == good


# ------------------------------------------------------------------ state, fallbacks, preview and outputs
def test_operating_point_output_finds_the_variables_by_name():
    """operating_point_output = the fresh controller's initial output, for a model with its states,
    inputs and outputs reordered too."""
    perm = model_from(SYN, [2, 3, 0, 1], [1, 0], [1, 0])
    for kw, u in (({}, (40.0, 18.0)), (dict(SOI_min=45.0, FQ_max=17.0), (45.0, 17.0))):
        s = ControllerSettings(law="dsmc", process_std=(20.0, 0.0, 0.0, 5.0), **kw)
        o = operating_point_output(perm, s)
        assert vals(o) == vals(CycleController(perm, s).initial_output())
        assert vals(o) == (*u, 7.0, 560.0, 900.0, 2500.0, 0)


def test_a_state_with_a_non_finite_command_or_reference_is_refused():
    """Outputs stay finite for a restored state too: set_state refuses NaN/inf outside the filter (a NaN
    ref_last would be held under a rejected reference and published as CA50_adm)."""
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
    assert o.status == Status.REF_REJECTED | Status.ESTIMATE_RESET and math.isfinite(o.CA50_adm) and (o.CA50_adm, o.IMEP_adm) == (8.0, 600.0)


def floats(v):
    return [floats(x) for x in v] if isinstance(v, list) else float(v)


def test_a_state_with_integer_entries_is_restored_as_floats():
    """A state written by hand (JSON integers) restores as the same numbers in float: saved again it
    is the float state, and a later reference of 8.5 CAD is not truncated to 8."""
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
    the target before the step (not the constant-target shortcut)."""
    c, d = dsmc_pair(preview=1)
    for _ in range(3):
        c.step(7.5, 590.0, 8.0, 600.0, [8.0], [600.0])
    o = c.step(7.8, 595.0, *new, [new[0]], [new[1]])
    u = SYN.u0 + d.u_eq_dev(c.kf.x_post, np.array([8.0, 600.0]) - SYN.y0, np.array(new) - SYN.y0)
    np.testing.assert_allclose([o.SOI, o.FQ], u, rtol=0, atol=1e-9)
    flat = SYN.u0 + d.u_eq_dev(c.kf.x_post, np.array(new) - SYN.y0)
    assert np.abs(u - flat).max() > 0.5


def test_a_shifted_plan_reports_the_admissible_reference_of_its_plan_at_the_commands_cycle():
    """Preview on, the target ahead differs from the command's: the shifted previous plan reports the
    admissible reference as the solve that made the plan did (y~ moved to the command's cycle), not y~
    of cycle k+N."""
    c = CycleController(SYN, ControllerSettings(N=3, preview=2))
    for _ in range(4):
        ok = c.step(7.5, 590.0, 8.0, 600.0, [9.0, 9.0], [650.0, 650.0])
    assert ok.status == Status.OK and (ok.CA50_adm, ok.IMEP_adm) == pytest.approx((8.0, 600.0), abs=1e-6)
    c.kf.x_prior[:] = [0.0, 50000.0, 0.0, 0.0]
    o = c.step(7.5, 590.0, 8.0, 600.0, [9.0, 9.0], [650.0, 650.0])
    assert o.status == Status.FALLBACK_SHIFTED
    assert (o.CA50_adm, o.IMEP_adm) == pytest.approx((ok.CA50_adm, ok.IMEP_adm), abs=1e-9)


def test_the_dsmc_fallback_aims_at_the_last_admissible_reference_not_the_target():
    """Target (6 CAD, 1100 kPa) is not admissible: after the plan runs out the fallback DSMC goes for
    the PSSC's last y~, and reports it."""
    c = CycleController(SYN, ControllerSettings(N=2))
    for _ in range(3):
        first = c.step(7.0, 560.0, 6.0, 1100.0)
    assert first.IMEP_adm < 1000.0
    for _ in range(2):
        c.kf.x_prior[:] = [0.0, 50000.0, 0.0, 0.0]
        o = c.step(7.0, 560.0, 6.0, 1100.0)
    assert o.status & Status.FALLBACK_DSMC
    _, d = dsmc_pair()
    u, _ = d.control(c.kf.x_post + SYN.x0, (first.CA50_adm, first.IMEP_adm))
    np.testing.assert_allclose([o.SOI, o.FQ], u, atol=1e-9)
    assert (o.CA50_adm, o.IMEP_adm) == pytest.approx((first.CA50_adm, first.IMEP_adm), abs=1e-12)


@pytest.mark.parametrize("ahead", [((9.0, 9.0), (600.0, 600.0)), ((8.0, 8.0), (650.0, 650.0))],
                         ids=["CA50-ahead", "IMEP-ahead"])
def test_a_previewed_step_of_one_target_alone_reaches_the_plan(ahead):
    """Constant target now, a step of CA50 (or IMEP) alone previewed: the PSSC plan's later moves follow
    the previewed targets (not the constant-target shortcut)."""
    flat, prev = (CycleController(SYN, ControllerSettings(N=3, preview=2)) for _ in range(2))
    for _ in range(3):
        a = flat.step(7.5, 590.0, 8.0, 600.0, [8.0, 8.0], [600.0, 600.0])
        b = prev.step(7.5, 590.0, 8.0, 600.0, *ahead)
        assert np.abs(prev.plan[1:] - flat.plan[1:]).max() > 0.1
        assert b.status == a.status == Status.OK


def test_a_rejected_preview_target_holds_the_one_before_with_ref_rejected():
    """NaN, implausible or non-numeric preview values are rejected one by one (REF_REJECTED, their
    indices in the message) and the target before them is held; a missing one is held silently;
    values beyond ``preview`` and, for the DSMC, all previews are not looked at."""
    s = ControllerSettings(N=4, preview=3)
    c, held, short = (CycleController(SYN, s) for _ in range(3))
    for _ in range(2):
        o = c.step(7.5, 590.0, 8.0, 600.0, [9.0, math.nan, 10.0], [650.0, 650.0, 1e7])
        h = held.step(7.5, 590.0, 8.0, 600.0, [9.0, 9.0, 9.0], [650.0, 650.0, 650.0])
        assert o.status == Status.REF_REJECTED and h.status == Status.OK
        assert o.message == "preview target(s) [2, 3] rejected: previous target held"
        assert vals(o)[:6] == vals(h)[:6]
        np.testing.assert_array_equal(c.plan, held.plan)
        s_ = short.step(7.5, 590.0, 8.0, 600.0, [9.0], [650.0])
        assert s_.status == Status.OK and s_.message == "" and vals(s_) == vals(h)
    o = c.step(7.5, 590.0, 8.0, 600.0, [9.0, "x", 9.0], [650.0, 650.0, 650.0])
    assert o.status == Status.REF_REJECTED and o.message == "preview target(s) [2] rejected: previous target held"
    o = c.step(math.nan, 590.0, math.nan, 600.0, [9.0, 9.0, 9.0], [650.0, math.inf, 650.0])
    assert o.message == ("reference rejected (CA50_ref=nan, IMEP_ref=600.0): last valid held; preview target(s) "
                         "[2] rejected: previous target held; measurement rejected (CA50=nan, IMEP=590.0): "
                         "filter update skipped")
    one = CycleController(SYN, ControllerSettings(N=4, preview=1))
    assert one.step(7.5, 590.0, 8.0, 600.0, [9.0, math.nan], [650.0, math.nan]).status == Status.OK
    d = CycleController(SYN, ControllerSettings(law="dsmc", preview=3))
    assert d.step(7.5, 590.0, 8.0, 600.0, [math.nan] * 3, [math.nan] * 3).status == Status.OK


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
    c.pssc, c.dsmc = None, None                   # the law's solve fails: an internal error
    o = c.step(7.0, 560.0, 8.0, 600.0)
    assert o.status == Status.INTERNAL_ERROR and o.solve_time == 0.0 and 0.0 < o.step_time < 1.0


def test_a_restored_diverged_estimate_publishes_the_operating_point_estimate():
    """The filter's restored posterior may have diverged (a state is restored as it was saved): the
    published T_soc/P_soc estimates are then the operating point's, finite."""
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
        u_prev = np.array(c.get_state()["u_last"])
        o = c.step(*y, *T[k + 1], [T[k + 2][0], T[k + 3][0]], [T[k + 2][1], T[k + 3][1]])
        adm = np.array([ref.admissible_target(t - SYN.y0 - d_prior) for t in traj])
        delta = (adm[:N] - adm[N]).ravel()
        d_post = c.kf.x_post[4:] if offset_free else np.zeros(2)
        r = ref.solve(c.kf.x_post[:4], traj[N] - SYN.y0 - d_post, delta=delta if delta.any() else None,
                      u_prev=u_prev)
        assert r.ok and o.status == Status.OK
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
    is, status OK (clipping is strict: v < lo, v > hi)."""
    found = 0
    for k in range(40):
        target = (8.0 + 0.037 * k, 600.0 + 3.1 * k)
        c = CycleController(SYN, law="dsmc")
        c.step(7.2, 566.0, *target)
        u = c.get_state()["u_last"]                 # the unclipped command (deviation)
        hi, lo = 40.0 + u[0], 18.0 + u[1]
        if hi - 40.0 != u[0] or lo - 18.0 != u[1]:
            continue                                # the bound would not be the command exactly
        e = CycleController(SYN, ControllerSettings(law="dsmc", SOI_max=hi, FQ_min=lo))
        o = e.step(7.2, 566.0, *target)
        assert (o.SOI, o.FQ) == (hi, lo) and o.status == Status.OK, o
        found += 1
    assert found >= 1


def test_reg_and_solver_options_reach_the_solver():
    """``reg`` is the QP's regularisation (a large one pulls y~ visibly) and ``solver_options`` go to
    the backend (Clarabel with max_iter = 1 fails: DSMC fallback naming it), not the PSSC's defaults."""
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
    assert o.status == Status.FALLBACK_DSMC and o.message == "PSSC failed (clarabel: MaxIterations); saturated DSMC"


def test_preview_targets_on_the_plausibility_bounds_are_accepted():
    """The preview's plausibility window is closed like the reference's."""
    s = ControllerSettings(N=2, preview=1, ref_CA50_range=(1.0, 11.0), ref_IMEP_range=(510.0, 690.0))
    c = CycleController(SYN, s)
    for ca, im, ok in ((1.0, 510.0, True), (11.0, 690.0, True), (0.99, 600.0, False), (11.01, 600.0, False),
                       (8.0, 509.0, False), (8.0, 691.0, False)):
        o = c.step(7.5, 590.0, 8.0, 600.0, [ca], [im])
        assert (o.status == Status.REF_REJECTED) != ok and o.status in (Status.OK, Status.REF_REJECTED), (ca, im, o)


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
    """ESTIMATE_RESET's message follows the rejections of the same step."""
    c = CycleController(SYN, ControllerSettings(law="dsmc"))
    c.step(7.0, 560.0, 8.0, 600.0)
    c.kf.x_prior[1] = math.nan
    o = c.step(math.nan, 560.0, 8.0, math.inf)
    assert o.status == Status.MEAS_REJECTED | Status.REF_REJECTED | Status.ESTIMATE_RESET
    assert o.message == ("reference rejected (CA50_ref=8.0, IMEP_ref=inf): last valid held; measurement rejected "
                         "(CA50=nan, IMEP=560.0): filter update skipped; state estimate non-finite: filter reset, "
                         "command held")


def test_the_internal_error_message_adds_to_the_rejections():
    """INTERNAL_ERROR's message follows the rejections of the same step."""
    c = CycleController(SYN, ControllerSettings(law="dsmc"))
    c.step(7.0, 560.0, 8.0, 600.0)
    c.dsmc = None                                 # the law's vectors fail: an internal error
    o = c.step(math.nan, 560.0, 8.0, 600.0)
    assert o.status == Status.MEAS_REJECTED | Status.INTERNAL_ERROR
    assert o.message == ("measurement rejected (CA50=nan, IMEP=560.0): filter update skipped; internal error "
                         "AttributeError: 'NoneType' object has no attribute 'load_vectors'; command held")


def test_a_model_process_std_that_is_not_a_sequence_is_refused_naming_it():
    """The model's own process_std (JSON key) is checked like the setting, naming it."""
    with pytest.raises(ValueError, match=r"^process_std must be a sequence of numbers, got 5\.0$"):
        CycleController(three_state_model({"process_std": 5.0}), law="dsmc")


@pytest.mark.parametrize("value", [5.0, ["a", 0.1, 0.2, 0.3], [[1.0], 0.1, 0.2, 0.3]])
def test_a_process_std_setting_that_is_not_numbers_is_refused_naming_it(value):
    with pytest.raises(ValueError, match=r"^process_std must be a sequence of numbers, got "):
        CycleController(SYN, ControllerSettings(law="dsmc", process_std=value))


def test_a_non_finite_admissible_reference_is_published_as_the_last_reference(monkeypatch):
    """CA50_adm and IMEP_adm are finite whatever the law returns: one non-finite admissible output
    (either of the two) publishes both of the last finite reference."""
    c = CycleController(SYN, ControllerSettings(N=2))
    solve = c.pssc.solve_vectors
    o = c.step(7.0, 560.0, 6.0, 1100.0)                 # not admissible: y~ is not the target
    assert math.isfinite(o.CA50_adm) and o.IMEP_adm < 1000.0
    for bad in (math.nan, math.inf):
        for i in range(2):
            def with_bad_y_tilde():
                z, status, msg, obj = solve()
                z = z.copy()
                z[c.pssc.nU + i] = bad
                return z, status, msg, obj
            monkeypatch.setattr(c.pssc, "solve_vectors", with_bad_y_tilde)
            o = c.step(7.0, 560.0, 6.0, 1100.0)
            assert o.status == Status.OK and (o.CA50_adm, o.IMEP_adm) == (6.0, 1100.0), (bad, i)


@pytest.mark.parametrize("value", ["yes", 1, None])
def test_steady_map_must_be_a_boolean(value):
    """steady_map is true or false; anything else is refused naming the setting and the value."""
    with pytest.raises(ValueError, match=rf"^steady_map must be true or false, got steady_map={value!r}$"):
        ControllerSettings(steady_map=value).validate()
