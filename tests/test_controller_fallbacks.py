"""Never crash, never NaN: infeasible problems, bad measurements/targets, bad settings."""
import math

import numpy as np
import pytest

from fmu_controller.controller import ControllerSettings, CycleController, Status
from fmu_controller.linear_model import synthetic_rcci_model

S = ControllerSettings()


@pytest.fixture(scope="module")
def model():
    return synthetic_rcci_model()


def check_output(o, s=S):
    for name in ("SOI", "FQ", "CA50_adm", "IMEP_adm", "T_soc_est", "P_soc_est", "solve_time"):
        assert math.isfinite(getattr(o, name)), (name, o)
    assert s.SOI_min - 1e-12 <= o.SOI <= s.SOI_max + 1e-12
    assert s.FQ_min - 1e-12 <= o.FQ <= s.FQ_max + 1e-12
    assert isinstance(o.status, int) and isinstance(o.message, str)


@pytest.mark.parametrize("objective,solver", [("qp", "daqp"), ("socp", "clarabel"), ("qp", "proxqp")])
def test_infeasible_state_falls_back(model, objective, solver):
    if solver not in __import__("qpsolvers").available_solvers:
        pytest.skip(f"{solver} not installed")
    """An estimate far outside the feasible region (e.g. after a sensor fault): the PSSC is
    infeasible; the shifted previous plan is used N-1 times, then the saturated DSMC, then the
    PSSC recovers.  (Plausible measurements alone do not make this fast model infeasible.)"""
    ctrl = CycleController(model, ControllerSettings(objective=objective, solver=solver))
    for _ in range(5):
        o = ctrl.step(7.0, 560.0, 8.0, 600.0)
        assert o.status == Status.OK
        check_output(o)
    plan = ctrl.plan.copy()
    ctrl.kf.x_prior[:] = [0.0, 50000.0, 0.0, 0.0]        # T_soc estimate 50,000 K off
    seen = []
    for i in range(15):
        o = ctrl.step(7.0, 560.0, 8.0, 600.0)
        check_output(o)
        seen.append(o.status)
        if i < ctrl.settings.N - 1:
            assert o.status == Status.FALLBACK_SHIFTED and "PSSC failed" in o.message
            np.testing.assert_allclose([o.SOI, o.FQ], plan[i + 1])      # shifted plan
    assert seen[ctrl.settings.N - 1] & Status.FALLBACK_DSMC
    assert seen[-1] == Status.OK


def test_fallback_dsmc_without_plan(model):
    ctrl = CycleController(model)
    ctrl.kf.x_prior[:] = [0.0, 50000.0, 0.0, 0.0]
    o = ctrl.step(7.0, 560.0, 8.0, 600.0)     # first call, infeasible, no previous plan
    assert o.status & Status.FALLBACK_DSMC and not o.status & Status.FALLBACK_SHIFTED
    check_output(o)


def test_mutually_exclusive_bounds_rejected(model):
    # IMEP_min = 1000 kPa is not reachable with FQ <= 24 mg: no admissible steady state at all
    with pytest.raises(ValueError, match="no admissible steady state"):
        CycleController(model, ControllerSettings(IMEP_min=1000.0, IMEP_max=1200.0))


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf"), 1e9, None, "7"])
def test_bad_measurement(model, bad):
    ctrl = CycleController(model)
    for _ in range(3):
        ctrl.step(7.0, 560.0, 8.0, 600.0)
    x_before = ctrl.kf.x_prior.copy()
    o = ctrl.step(bad, 560.0, 8.0, 600.0)
    check_output(o)
    assert o.status & Status.MEAS_REJECTED and "measurement rejected" in o.message
    assert not o.status & Status.INTERNAL_ERROR
    np.testing.assert_allclose(ctrl.kf.x_post, x_before)   # no correction: posterior = prior
    o = ctrl.step(7.0, bad, 8.0, 600.0)
    assert o.status & Status.MEAS_REJECTED
    check_output(o)
    o = ctrl.step(7.0, 560.0, 8.0, 600.0)
    assert o.status == Status.OK


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), 1e7, None])
def test_bad_reference_holds_last(model, bad):
    ctrl = CycleController(model)
    for _ in range(30):
        o = ctrl.step(7.0, 560.0, 9.0, 650.0)
    o = ctrl.step(7.0, 560.0, bad, 650.0)
    check_output(o)
    assert o.status & Status.REF_REJECTED
    assert (o.CA50_adm, o.IMEP_adm) == pytest.approx((9.0, 650.0), abs=1e-6)
    o = ctrl.step(7.0, 560.0, 9.0, bad)
    assert o.status & Status.REF_REJECTED
    check_output(o)


def test_nan_everything_and_dsmc_law(model):
    for law in ("pssc", "dsmc"):
        ctrl = CycleController(model, ControllerSettings(law=law))
        for _ in range(20):
            o = ctrl.step(float("nan"), float("nan"), float("nan"), float("nan"))
            check_output(o)
            assert o.status & Status.MEAS_REJECTED and o.status & Status.REF_REJECTED
        o = ctrl.step(7.0, 560.0, 6.0, 900.0)      # inadmissible: DSMC saturates
        check_output(o)


def test_internal_error_is_caught(model):
    ctrl = CycleController(model)
    ctrl.step(7.0, 560.0, 8.0, 600.0)
    ctrl.pssc = None            # sabotage: the next law evaluation raises inside step()
    ctrl.dsmc = None
    o = ctrl.step(7.0, 560.0, 8.0, 600.0)
    check_output(o)
    assert o.status & Status.INTERNAL_ERROR and "internal error" in o.message


@pytest.mark.parametrize("fused", [True, False])
def test_a_non_finite_command_from_the_law_is_an_internal_error_that_holds_the_last_command(model, monkeypatch, fused):
    """A law that returns NaN (the DSMC's Eq. 7 here, on the measurement-rejected route if fused): the
    command is not used; INTERNAL_ERROR names it and the last command is held (the outputs stay finite)."""
    ctrl = CycleController(model, ControllerSettings(law="dsmc"), fused=fused)
    last = ctrl.step(7.0, 560.0, 8.0, 600.0)
    monkeypatch.setattr(ctrl.dsmc, "u_eq_dev", lambda *a: np.array([0.0, math.nan]))
    o = ctrl.step(float("nan") if fused else 7.0, 560.0, 8.0, 600.0)
    check_output(o)
    assert o.status & Status.INTERNAL_ERROR and (o.SOI, o.FQ) == (last.SOI, last.FQ)
    assert o.message.endswith("internal error FloatingPointError: non-finite command; command held")


@pytest.mark.parametrize("kw,name,value", [
    (dict(beta_CA50=1.2), "beta_CA50", "1.2"),
    (dict(beta_IMEP=-1.0), "beta_IMEP", "-1.0"),
    (dict(FQ_min=25.0), "FQ_min", "25.0"),
    (dict(SOI_min=60.0, SOI_max=20.0), "SOI_min", "60.0"),
    (dict(CA50_min=float("nan")), "CA50_min", "nan"),
    (dict(IMEP_max=float("inf")), "IMEP_max", "inf"),
    (dict(N=0), "N", "0"),
    (dict(N=2.5), "N", "2.5"),
    (dict(lam=1.0), "lam", "1.0"),
    (dict(objective="lp"), "objective", "lp"),
    (dict(law="pid"), "law", "pid"),
    (dict(meas_std_CA50=0.0), "meas_std_CA50", "0.0"),
])
def test_bad_settings(model, kw, name, value):
    with pytest.raises(ValueError) as ei:
        CycleController(model, ControllerSettings(**kw))
    assert name in str(ei.value) and value in str(ei.value), str(ei.value)


def test_settings_from_dict_lambda_alias(model):
    s = ControllerSettings.from_dict({"lambda": 0.95, "N": 3})
    assert s.lam == 0.95 and s.N == 3
    with pytest.raises(ValueError, match="unknown controller setting"):
        ControllerSettings.from_dict({"horizon": 3})
    with pytest.raises(ValueError, match="not installed"):
        CycleController(model, ControllerSettings(solver="nonexistent"))


def test_law_keyword_and_initial_output(model):
    ctrl = CycleController(model, ControllerSettings(), law="dsmc")
    assert ctrl.settings.law == "dsmc" and ctrl.pssc is None
    o = ctrl.initial_output()
    check_output(o)
    assert o.status == 0 and (o.SOI, o.FQ) == pytest.approx(tuple(model.u0))
    assert (o.CA50_adm, o.IMEP_adm) == pytest.approx(tuple(model.y0))
    with pytest.raises(ValueError, match="law"):
        CycleController(model, law="mpc")


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
@pytest.mark.parametrize("law", ["pssc", "dsmc"])
@pytest.mark.parametrize("prior", [1e200, float("nan")], ids=["overflow", "nan"])
@pytest.mark.parametrize("measured", [(7.0, 560.0), (float("nan"), 560.0)], ids=["fused-route", "skip-correct"])
def test_non_finite_estimate_resets_the_filter_with_status_32(model, law, prior, measured):
    """A diverged estimate (1e200 K: x'x overflows to inf; or NaN) is caught after the filter update,
    on the fused route (plausible measurement) and on the skip-correct one: ESTIMATE_RESET, the last
    command held, the filter back at the operating point; the next cycle is normal again."""
    ctrl = CycleController(model, ControllerSettings(law=law))
    for _ in range(5):
        last = ctrl.step(7.0, 560.0, 8.0, 600.0)
    ctrl.kf.x_prior[:] = [0.0, prior, 0.0, 0.0]
    o = ctrl.step(*measured, 8.0, 600.0)
    check_output(o)
    assert o.status & Status.ESTIMATE_RESET and "filter reset" in o.message, o
    assert not o.status & Status.INTERNAL_ERROR
    assert (o.SOI, o.FQ) == (last.SOI, last.FQ)                       # command held
    np.testing.assert_array_equal(ctrl.kf.x_post, np.zeros(ctrl.kf.na))  # reset to the operating point
    assert (o.T_soc_est, o.P_soc_est) == pytest.approx(tuple(model.x0[1:3]))
    assert np.all(np.isfinite(ctrl.kf.x_prior))
    o = ctrl.step(7.0, 560.0, 8.0, 600.0)
    check_output(o)
    assert not o.status & (Status.ESTIMATE_RESET | Status.INTERNAL_ERROR), o
