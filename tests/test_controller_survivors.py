"""controller.py: properties that the mutation run's survivors broke (tests/mutation/report.md).

Kept apart from test_controller_cycle.py so that adding them leaves mutmut's earlier verdicts valid
(a new test can only kill more mutants)."""
import json
import math

import numpy as np
import pytest

from fmu_controller.controller import ControllerSettings, CycleController, operating_point_output

from test_controller_cycle import SYN, model_from, vals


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
