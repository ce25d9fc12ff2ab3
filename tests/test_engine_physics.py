"""Plain-Python physics tests of the RCCI engine model (fmu_plant.engine)."""
import json
import math

import numpy as np
import pytest

from fmu_plant.engine import (
    CA50_MISFIRE, FQ0, FQ_LIMITS, SOI0, SOI_LIMITS, OperatingConditions,
    RCCIEngineModel, Variability, cycle_period,
)

SOI_GRID = np.linspace(20.0, 60.0, 5)
FQ_GRID = np.linspace(15.0, 24.0, 5)


@pytest.fixture(scope="module")
def model():
    return RCCIEngineModel()


@pytest.fixture(scope="module")
def ss_map(model):
    """Steady-state CA50 / IMEP / T_soc / P_soc on a 5x5 grid of the input box."""
    out = {k: np.zeros((5, 5)) for k in ("CA50", "IMEP", "T_soc", "P_soc")}
    for i, s in enumerate(SOI_GRID):
        for j, f in enumerate(FQ_GRID):
            r = model.steady_state(s, f)
            assert not r.misfire
            out["CA50"][i, j] = r.CA50_true
            out["IMEP"][i, j] = r.IMEP_true
            out["T_soc"][i, j] = r.T_soc
            out["P_soc"][i, j] = r.P_soc
    return out


# ---------------------------------------------------------------- dynamics
def test_operating_point_and_settling():
    m = RCCIEngineModel()
    ss = m.steady_state(SOI0, FQ0)
    assert 2.0 <= ss.CA50_true <= 12.0
    assert 550.0 <= ss.IMEP_true <= 610.0
    assert not ss.misfire and ss.burned_fraction > 0.99
    for T_res0 in (450.0, 1400.0):           # cold / hot residual perturbation
        m.set_state({"T_res": T_res0})
        res = [m.step(SOI0, FQ0) for _ in range(20)]
        assert abs(res[0].CA50_true - ss.CA50_true) > 1.0   # it was perturbed
        last = res[-1]
        assert abs(last.CA50_true - ss.CA50_true) < 0.05
        assert abs(last.IMEP_true - ss.IMEP_true) < 0.5
        assert abs(last.T_res - ss.T_res) < 0.5
        for r in res[1:]:
            assert 2.0 <= r.CA50_true <= 12.0 and 450.0 <= r.IMEP_true <= 750.0


def test_reset_returns_steady_state_and_step_keeps_it():
    m = RCCIEngineModel()
    r0 = m.reset(30.0, 20.0)
    r1 = m.step(30.0, 20.0)
    assert r1.CA50_true == pytest.approx(r0.CA50_true, abs=1e-5)
    assert r1.IMEP_true == pytest.approx(r0.IMEP_true, abs=1e-4)


# ------------------------------------------------------- calibration / map
def test_envelope(model, ss_map):
    # CA50 over the SOI range at nominal fuel: about 2-12 CAD aTDC
    c = [model.steady_state(s, FQ0).CA50_true for s in (20.0, 60.0)]
    assert 0.0 <= c[0] <= 4.0 and 10.0 <= c[1] <= 14.0
    # Fig. 3 of the paper: FQ_min = 19 mg must cut off the low IMEP levels
    i15 = model.steady_state(SOI0, 15.0).IMEP_true
    i19 = model.steady_state(SOI0, 19.0).IMEP_true
    i24 = model.steady_state(SOI0, 24.0).IMEP_true
    assert 450.0 <= i15 <= 500.0
    assert 570.0 <= i19 <= 610.0
    assert 700.0 <= i24 <= 780.0
    assert ss_map["IMEP"].min() > 400.0 and ss_map["IMEP"].max() < 800.0


def test_sensitivities_over_box(ss_map):
    dS, dF = SOI_GRID[1] - SOI_GRID[0], FQ_GRID[1] - FQ_GRID[0]
    dIMEP_dFQ = np.diff(ss_map["IMEP"], axis=1) / dF
    assert dIMEP_dFQ.min() >= 25.0 and dIMEP_dFQ.max() <= 45.0
    dCA50_dSOI = np.diff(ss_map["CA50"], axis=0) / dS
    assert np.all(dCA50_dSOI > 0.05)       # one sign: earlier SOI -> later CA50
    dCA50_dFQ = np.diff(ss_map["CA50"], axis=1) / dF
    assert np.all(dCA50_dFQ < -0.2)        # more fuel advances CA50, noticeably
    # T_soc and P_soc are states of the linear design model: must move
    assert np.ptp(ss_map["T_soc"]) > 5.0
    assert np.ptp(ss_map["P_soc"]) > 20.0


@pytest.mark.parametrize("FQ", [15.0, 19.5, 24.0])
def test_dCA50_dSOI_sign_at_box_edges(model, FQ):
    """One-sided 1-CAD differences at both SOI edges keep the sign (the
    SOI 'hook' of RCCI lies outside the box)."""
    f = lambda s: model.steady_state(s, FQ).CA50_true
    assert f(21.0) - f(20.0) > 0.05
    assert f(60.0) - f(59.0) > 0.05


def test_sensitivities_smooth_local(model):
    """Central differences at the nominal point agree with one-sided ones
    (smooth map, usable for linearisation)."""
    h = 0.5
    f = lambda s, q: model.steady_state(s, q).CA50_true
    c = (f(SOI0 + h, FQ0) - f(SOI0 - h, FQ0)) / (2 * h)
    r = (f(SOI0 + h, FQ0) - f(SOI0, FQ0)) / h
    assert c == pytest.approx(r, rel=0.05)


# ------------------------------------------------------------- physics
def test_motored_cycle_vs_polytropic():
    """FQ = 0: peak p, T vs the polytropic estimate p_ivc r_eff^n, T_ivc r_eff^(n-1),
    r_eff = V_ivc / V_tdc.  n = gamma(T_mean) of the model's gas, T_mean =
    mean of T_ivc and the isentropic T_tdc: the adiabatic exponent; wall heat loss
    lowers the real compression slightly, so the trace lies within 3 % below."""
    m = RCCIEngineModel()
    m.reset(SOI0, 0.0)
    tr = m.trace(SOI0, 0.0)
    r = tr["result"]
    assert r.misfire and r.Q_released == 0.0
    rc = m.CR_eff
    n = 1.35
    for _ in range(20):                       # T_mean consistent with n
        T_tdc = r.T_ivc * rc ** (n - 1.0)
        n = float(m.gamma(0.5 * (r.T_ivc + T_tdc)))
    p_est = r.P_ivc * rc ** n
    T_est = r.T_ivc * rc ** (n - 1.0)
    assert r.p_max == pytest.approx(p_est, rel=0.03)
    assert r.T_max == pytest.approx(T_est, rel=0.03)
    assert r.p_max < p_est and r.T_max < T_est     # heat loss, not gain
    assert abs(tr["theta"][np.argmax(tr["p"])]) <= 1.0
    assert r.IMEP_true < 0.0 and r.IMEP_true > -40.0   # motored: small loss


@pytest.mark.parametrize("SOI,FQ", [(SOI0, FQ0), (20.0, 24.0), (60.0, 15.0), (40.0, 8.0), (72.0, 19.0)])
def test_heat_release_balance(SOI, FQ):
    """Apparent heat release from the p-V trace (first law, standard
    discretisation) + wall heat = combustion_efficiency * FQ * LHV within 1 %."""
    m = RCCIEngineModel()
    m.reset(SOI, FQ)
    tr = m.trace(SOI, FQ)
    r = tr["result"]
    p, V, g = tr["p"] * 1e3, tr["V"], tr["gamma"]
    dQ = g / (g - 1) * 0.5 * (p[1:] + p[:-1]) * np.diff(V) \
        + 1 / (g - 1) * 0.5 * (V[1:] + V[:-1]) * np.diff(p)
    Q_gross = dQ.sum() + tr["Q_wall_cum"][-1]
    Q_fuel = r.combustion_efficiency * FQ * 1e-6 * m.LHV
    assert Q_gross == pytest.approx(Q_fuel, rel=0.01)
    assert r.Q_released == pytest.approx(Q_fuel, rel=1e-9)
    assert tr["Q_cum"][-1] == pytest.approx(Q_fuel, rel=1e-6)
    # ideal-gas consistency and CA50 from the burn profile
    assert np.allclose(p * V / (tr["mass"] * 287.0), tr["T"], rtol=1e-6)
    xb = tr["burned_fraction"]
    ca50 = np.interp(0.5 * xb[-1], xb, tr["theta"])
    assert ca50 == pytest.approx(r.CA50_true, abs=0.1)
    # IMEP equals the closed-cycle p dV integral / V_d
    W = np.dot(0.5 * (p[1:] + p[:-1]), np.diff(V))
    assert r.IMEP_true == pytest.approx(W / m.V_d * 1e-3, rel=1e-9)


def _blowdown_residual(m, p_evo_kPa, T_evo, g):
    """MODEL.md section 7: T_res = T_w + kappa (T_bd - T_w), T_bd = T_evo (P_exh / p_evo)^((g - 1) / g)."""
    prm = m.params
    T_bd = T_evo * (prm.P_exh / p_evo_kPa) ** ((g - 1.0) / g)
    return prm.T_wall + prm.kappa_exh * (T_bd - prm.T_wall)


def test_a_motored_cycle_reports_the_work_heat_and_blowdown_of_its_trace():
    """FQ = 0: no burn; IMEP is the p-V work of the trace over V_d, the wall heat its cumulative wall heat,
    T_res the blowdown of its EVO state with gamma(T_evo); the trace is the motored one, its heat sums start
    at zero."""
    m = RCCIEngineModel()
    m.reset(SOI0, 0.0)
    tr = m.trace(SOI0, 0.0)
    r = tr["result"]
    p, V, T = tr["p"] * 1e3, tr["V"], tr["T"]
    assert not r.ignited and r.burned_fraction == 0.0
    W = np.dot(0.5 * (p[1:] + p[:-1]), np.diff(V))
    assert r.IMEP_true == pytest.approx(W / m.V_d * 1e-3, rel=1e-12)
    assert r.Q_wall == pytest.approx(tr["Q_wall_cum"][-1], rel=1e-12)
    g = float(m.gamma(T[-1]))
    assert r.T_res == pytest.approx(_blowdown_residual(m, tr["p"][-1], T[-1], g), rel=1e-12)
    np.testing.assert_array_equal(tr["p_motored"], tr["p"])
    np.testing.assert_array_equal(tr["T_motored"], tr["T"])
    assert tr["Q_cum"][0] == 0.0 and tr["Q_wall_cum"][0] == 0.0 and tr["Q_cum"][-1] == 0.0


@pytest.mark.parametrize("SOI,FQ", [(SOI0, FQ0), (60.0, 15.0), (90.0, 10.0)])   # the last burns until EVO
def test_a_fired_cycle_follows_its_motored_trace_until_soc_and_blows_down_from_evo(SOI, FQ):
    """Before SOC the fired trace is the motored one (pressure in kPa, temperature in K); the burned fraction
    and the wall heat are the trace's at EVO, T_res the blowdown of its EVO state with the gamma of its last
    interval."""
    m = RCCIEngineModel()
    m.reset()                                      # from the nominal residual
    tr = m.trace(SOI, FQ)
    r = tr["result"]
    before = tr["theta"] < r.SOC - 1.0
    assert r.ignited and before.sum() > 50
    np.testing.assert_allclose(tr["p_motored"][before], tr["p"][before], rtol=1e-12)
    np.testing.assert_allclose(tr["T_motored"][before], tr["T"][before], rtol=1e-12)
    assert tr["p_motored"][0] == pytest.approx(r.P_ivc, rel=1e-6)   # the motored table: to 1e-6
    assert tr["T_motored"][0] == pytest.approx(r.T_ivc, rel=1e-6)
    assert tr["Q_cum"][0] == 0.0 and tr["Q_wall_cum"][0] == 0.0
    assert r.burned_fraction == tr["burned_fraction"][-1]                  # at EVO
    assert r.Q_wall == pytest.approx(tr["Q_wall_cum"][-1], rel=1e-12)
    assert r.T_res == pytest.approx(_blowdown_residual(m, tr["p"][-1], tr["T"][-1], tr["gamma"][-1]), rel=1e-12)


@pytest.mark.parametrize("SOI", [SOI0, 40.5, 33.25])
def test_the_cycle_converges_as_the_crank_angle_grid_is_refined(SOI):
    """Halving the grid step (1 -> 0.5 CAD) moves the steady SOC and CA50 by less than 0.02 CAD and IMEP
    by less than 0.05 %: the knock integral, its start at SOI and the burn are resolved, not gridded."""
    from fmu_plant.parameters import EngineParameters

    coarse = RCCIEngineModel().steady_state(SOI, FQ0)
    fine = RCCIEngineModel(params=EngineParameters(dtheta=0.5)).steady_state(SOI, FQ0)
    assert fine.SOC == pytest.approx(coarse.SOC, abs=0.02)
    assert fine.CA50_true == pytest.approx(coarse.CA50_true, abs=0.02)
    assert fine.IMEP_true == pytest.approx(coarse.IMEP_true, rel=5e-4)


@pytest.mark.parametrize("dtheta", [1.0, 0.5])
def test_soc_is_continuous_in_soi_across_the_grid_nodes(dtheta):
    """The knock integral starts at -SOI between grid nodes (interpolated): SOI 1e-7 CAD either side of a
    node (41, and 40.5) moves SOC by about that much times dSOC/dSOI, no jump."""
    from fmu_plant.parameters import EngineParameters

    m = RCCIEngineModel(params=EngineParameters(dtheta=dtheta))
    m.set_state({"T_res": 724.4})
    state = m.get_state()
    for node in (41.0, 40.5):
        soc = []
        for soi in (node - 1e-7, node + 1e-7):
            m.set_state(state)
            soc.append(m.step(soi, FQ0).SOC)
        assert abs(soc[1] - soc[0]) < 1e-6, (node, soc)


def test_without_fuel_nothing_ignites_even_in_a_hot_charge():
    """FQ = 0 at T_in = 450 K (where the knock integral of the bare charge reaches its threshold): no SOC,
    the misfire CA50 placeholder."""
    m = RCCIEngineModel(OperatingConditions(T_in=450.0))
    m.reset(SOI0, FQ0)
    r = m.step(SOI0, 0.0)
    assert not r.ignited and r.misfire and r.CA50_true == CA50_MISFIRE and r.SOC == m.params.theta_soc_late


def test_ignition_counts_only_up_to_theta_soc_late():
    """From the nominal residual, the nominal cycle ignites at the same SOC with theta_soc_late half a CAD
    after it, and misfires (SOC reported at theta_soc_late) with theta_soc_late half a CAD before it."""
    from fmu_plant.parameters import EngineParameters

    nominal = RCCIEngineModel().steady_state(SOI0, FQ0)
    for late, ignites in ((nominal.SOC + 0.5, True), (nominal.SOC - 0.5, False)):
        m = RCCIEngineModel(params=EngineParameters(theta_soc_late=late))
        m.set_state({"T_res": nominal.T_res})
        r = m.step(SOI0, FQ0)
        assert r.ignited is ignites
        assert r.SOC == pytest.approx(nominal.SOC if ignites else late, abs=1e-9)


@pytest.mark.parametrize("FQ", [40.0, 55.0])
def test_a_rich_mixture_burns_at_most_one_over_phi_of_its_fuel(FQ):
    """phi > 1 is oxygen-limited (MODEL.md): the efficiency is the lean law eta_max phi^2/(phi^2+phi_eta^2)
    divided by phi, times the burned fraction."""
    m = RCCIEngineModel()
    m.reset(SOI0, FQ0)
    r = m.step(SOI0, FQ)
    prm = m.params
    assert 1.0 < r.phi < 2.0 and r.ignited
    lean = prm.eta_max * r.phi ** 2 / (r.phi ** 2 + prm.phi_eta ** 2)
    assert r.combustion_efficiency == pytest.approx(lean / r.phi * r.burned_fraction, rel=1e-12)


def test_the_combustion_efficiency_stays_within_0_and_1_under_a_large_variability():
    """The efficiency perturbation of the cyclic variability (MODEL.md) cannot burn more than the fuel:
    with cv_IMEP = 100 kPa some cycles draw efficiency perturbations beyond +16 % (eta_max = 0.86), and the
    efficiency (the clipped one times the burned fraction, just below 1) stays within [0, 1]."""
    m = RCCIEngineModel(variability=Variability(cv_IMEP=100.0, seed=1))
    assert m.sigma_eta > 0.16
    eff = [m.step(SOI0, FQ0).combustion_efficiency for _ in range(60)]
    assert 0.0 <= min(eff) and 0.999 < max(eff) <= 1.0


def test_picard_converged():
    m = RCCIEngineModel()
    r3 = m.trace(SOI0, FQ0)["result"]
    m.N_PICARD_FIRE = 8
    m.N_PICARD_MOT = 8
    r8 = m.trace(SOI0, FQ0)["result"]
    assert r3.IMEP_true == pytest.approx(r8.IMEP_true, rel=3e-3)
    assert r3.CA50_true == pytest.approx(r8.CA50_true, abs=0.05)


def test_trace_does_not_change_state_and_predicts_step():
    m = RCCIEngineModel(variability=Variability(cv_CA50=2, cv_IMEP=25, seed=3))
    m.step(35.0, 20.0)
    st = json.dumps(m.get_state())
    tr = m.trace(30.0, 21.0)
    assert json.dumps(m.get_state()) == st
    r = m.step(30.0, 21.0)
    assert r.IMEP_true == pytest.approx(tr["result"].IMEP_true, rel=1e-12)
    assert r.CA50_true == pytest.approx(tr["result"].CA50_true, abs=1e-12)
    for k in ("theta", "V", "p", "T", "burned_fraction", "Q_cum"):
        assert np.all(np.isfinite(tr[k])) and len(tr[k]) == len(tr["theta"])


# --------------------------------------------------------- misfire
def test_misfire_late_ignition_and_cold_residual():
    m = RCCIEngineModel()
    fired = m.reset(SOI0, FQ0)
    r = m.step(90.0, 5.0)                  # very early SOI + very lean: no SOC
    assert r.misfire and not r.ignited
    assert r.IMEP_true < 50.0 and r.Q_released == 0.0
    assert r.T_res < fired.T_res - 200.0   # colder residual
    assert r.CA50_true == CA50_MISFIRE
    nxt = m.step(SOI0, FQ0)                # next cycle sees the cold residual
    assert nxt.T_ivc < fired.T_ivc - 5.0
    assert nxt.CA50_true > fired.CA50_true + 1.0
    # recovers afterwards
    for _ in range(20):
        last = m.step(SOI0, FQ0)
    assert last.CA50_true == pytest.approx(fired.CA50_true, abs=0.05)


def test_misfire_motored_low_fuel_and_cold_intake():
    m = RCCIEngineModel()
    m.reset()
    r = m.step(SOI0, 0.0)
    assert r.misfire and r.Q_released == 0.0 and r.combustion_efficiency == 0.0
    r = m.step(SOI0, 2.0)                  # extremely lean: partial burn / misfire
    assert r.misfire and r.IMEP_true < 50.0
    m.reset()
    r = m.step(90.0, 10.0)                 # ignites, but very late: partial burn
    assert r.ignited and r.misfire and 0.0 < r.combustion_efficiency < 0.43
    assert r.IMEP_true < 200.0 and r.CA50_true > 25.0
    cold = RCCIEngineModel(OperatingConditions(T_in=300.0))
    s = cold.steady_state(SOI0, FQ0)
    assert s.misfire and s.IMEP_true < 50.0


# ------------------------------------------------------ variability / RNG
def _run(m, n, SOI=SOI0, FQ=FQ0):
    out = [m.step(SOI, FQ) for _ in range(n)]
    return (np.array([o.CA50 for o in out]), np.array([o.IMEP for o in out]),
            np.array([o.CA50_true for o in out]), np.array([o.IMEP_true for o in out]))


def test_seed_reproducibility():
    v = Variability(cv_CA50=2.0, cv_IMEP=25.0, noise_CA50=0.5, noise_IMEP=5.0, seed=7)
    a = _run(RCCIEngineModel(variability=v), 50)
    b = _run(RCCIEngineModel(variability=v), 50)
    for x, y in zip(a, b):
        assert np.array_equal(x, y)
    c = _run(RCCIEngineModel(variability=Variability(2.0, 25.0, 0.5, 5.0, seed=8)), 50)
    assert not np.array_equal(a[0], c[0]) and not np.array_equal(a[1], c[1])
    # reset re-seeds: same trajectory again
    m = RCCIEngineModel(variability=v)
    a1 = _run(m, 20)
    m.reset()
    a2 = _run(m, 20)
    assert np.array_equal(a1[0], a2[0])
    # off by default: deterministic, seed irrelevant
    d1 = _run(RCCIEngineModel(variability=Variability(seed=1)), 5)
    d2 = _run(RCCIEngineModel(variability=Variability(seed=2)), 5)
    assert np.array_equal(d1[0], d2[0]) and np.ptp(d1[0]) < 1e-9


def test_state_roundtrip_json():
    v = Variability(cv_CA50=2.0, cv_IMEP=25.0, noise_CA50=1.0, seed=11)
    m = RCCIEngineModel(variability=v)
    _run(m, 7, 30.0, 21.0)
    st = json.loads(json.dumps(m.get_state()))
    a = _run(m, 10, 45.0, 18.0)
    m2 = RCCIEngineModel(variability=v)
    m2.set_state(st)
    b = _run(m2, 10, 45.0, 18.0)
    for x, y in zip(a, b):
        assert np.array_equal(x, y)


@pytest.mark.parametrize("cv_CA50,cv_IMEP", [(2.0, 25.0), (1.0, 10.0)])
def test_cyclic_variability_std(cv_CA50, cv_IMEP):
    m = RCCIEngineModel(variability=Variability(cv_CA50=cv_CA50, cv_IMEP=cv_IMEP, seed=5))
    ca, im, ca_t, im_t = _run(m, 2000)
    assert np.array_equal(ca, ca_t) and np.array_equal(im, im_t)   # no meas. noise
    assert ca_t.std() == pytest.approx(cv_CA50, rel=0.25)
    assert im_t.std() == pytest.approx(cv_IMEP, rel=0.25)


def test_measurement_noise_is_additive():
    m = RCCIEngineModel(variability=Variability(noise_CA50=1.5, noise_IMEP=20.0, seed=2))
    ca, im, ca_t, im_t = _run(m, 2000)
    assert np.ptp(ca_t) < 1e-9 and np.ptp(im_t) < 1e-9      # physics untouched
    assert (ca - ca_t).std() == pytest.approx(1.5, rel=0.1)
    assert (im - im_t).std() == pytest.approx(20.0, rel=0.1)


# --------------------------------------------------------- robustness
def test_random_inputs_no_exception_no_nan():
    rng = np.random.default_rng(123)
    m = RCCIEngineModel(variability=Variability(cv_CA50=2.0, cv_IMEP=25.0,
                                                noise_CA50=0.5, noise_IMEP=5.0, seed=9))
    extremes = [(SOI_LIMITS[0], FQ_LIMITS[0]), (SOI_LIMITS[1], FQ_LIMITS[1]),
                (SOI_LIMITS[0], FQ_LIMITS[1]), (SOI_LIMITS[1], FQ_LIMITS[0]),
                (SOI_LIMITS[1], 19.0), (SOI_LIMITS[0], 19.0)]
    n_mis = 0
    for k in range(10_000):
        if k % 97 == 0:
            soi, fq = extremes[(k // 97) % len(extremes)]
        else:
            soi, fq = rng.uniform(20.0, 60.0), rng.uniform(15.0, 24.0)
        r = m.step(soi, fq)
        vals = (r.CA50, r.IMEP, r.CA50_true, r.IMEP_true, r.T_soc, r.P_soc, r.SOC,
                r.burned_fraction, r.combustion_efficiency, r.Q_released, r.T_res)
        assert all(math.isfinite(x) for x in vals), (k, soi, fq, r)
        assert 0.0 <= r.burned_fraction <= 1.0 and 0.0 <= r.combustion_efficiency <= 1.0
        assert 200.0 < r.T_res < 3000.0
        n_mis += r.misfire
    assert n_mis > 0       # the extreme points do misfire



# ------------------------------------------------------------ validation
@pytest.mark.parametrize("SOI,FQ,name", [
    (float("nan"), 19.0, "SOI"), (40.0, float("inf"), "FQ"), (-1.0, 19.0, "SOI"),
    (95.0, 19.0, "SOI"), (40.0, -0.5, "FQ"), (40.0, 61.0, "FQ"), ("x", 19.0, "SOI"),
])
def test_invalid_inputs(model, SOI, FQ, name):
    with pytest.raises(ValueError, match=name):
        model.step(SOI, FQ)
    with pytest.raises(ValueError, match=name):
        model.steady_state(SOI, FQ)
    with pytest.raises(ValueError, match=name):
        model.trace(SOI, FQ)


def test_invalid_conditions_and_variability():
    with pytest.raises(ValueError, match=r"T_in = -5 K: must be a finite number > 0"):
        OperatingConditions(T_in=-5).validate()
    for kw, name in [(dict(PR=150.0), "PR = 150.0"), (dict(PR=float("nan")), "PR"),
                     (dict(P_in=0.0), "P_in = 0.0"), (dict(N_e=float("inf")), "N_e"),
                     (dict(T_in=float("nan")), "T_in")]:
        with pytest.raises(ValueError, match=name):
            OperatingConditions(**kw).validate()
        with pytest.raises(ValueError, match=name):
            RCCIEngineModel(OperatingConditions(**kw))
    for kw, name in [(dict(cv_CA50=-1.0), "cv_CA50 = -1.0"), (dict(cv_IMEP=float("nan")), "cv_IMEP"),
                     (dict(noise_CA50=float("inf")), "noise_CA50"), (dict(noise_IMEP=-2), "noise_IMEP"),
                     (dict(seed=-1), "seed")]:
        with pytest.raises(ValueError, match=name):
            Variability(**kw).validate()
        with pytest.raises(ValueError, match=name):
            RCCIEngineModel(variability=Variability(**kw))
    OperatingConditions().validate()
    Variability().validate()


def test_cycle_period():
    assert cycle_period(1000.0) == pytest.approx(0.12)
    assert cycle_period(2000.0) == pytest.approx(0.06)


# ------------------------------------------- input and state handling (the boundaries are the spec)
def test_input_box_limits_are_inclusive_and_messages_exact():
    m = RCCIEngineModel()
    for soi, fq in ((SOI_LIMITS[0], FQ_LIMITS[0]), (SOI_LIMITS[1], FQ_LIMITS[1]), (40, 19)):
        r = m.step(soi, fq)
        assert (r.SOI, r.FQ) == (float(soi), float(fq)) and type(r.SOI) is float and type(r.FQ) is float
    for soi, fq, text in ((float(np.nextafter(90.0, 91.0)), 19.0, "SOI = 90.00000000000001 CAD bTDC: must be within "
                           "[0.0, 90.0] CAD bTDC"),
                          (-1e-12, 19.0, "SOI = -1e-12 CAD bTDC: must be within [0.0, 90.0] CAD bTDC"),
                          (40.0, float(np.nextafter(60.0, 61.0)), "FQ = 60.00000000000001 mg/cycle: must be within "
                           "[0.0, 60.0] mg/cycle"),
                          (None, 19.0, "SOI = None: must be a finite number"),
                          (40.0, float("nan"), "FQ = nan mg/cycle: must be a finite number")):
        with pytest.raises(ValueError) as err:
            m.step(soi, fq)
        assert str(err.value) == text


@pytest.mark.parametrize("name, ok, bad, text", [
    ("PR", (0.0, 100.0), (-1e-9, 100.000001), "must be within [0.0, 100.0] %"),
    ("T_in", (200.0, 600.0), (199.99, 600.01), "must be within [200.0, 600.0] K"),
    ("P_in", (20.0, 400.0), (19.99, 400.01), "must be within [20.0, 400.0] kPa"),
    ("N_e", (300.0, 6000.0), (299.9, 6000.1), "must be within [300.0, 6000.0] rpm"),
])
def test_operating_condition_ranges_are_inclusive(name, ok, bad, text):
    for v in ok:
        OperatingConditions(**{name: v}).validate()
    for v in bad:
        with pytest.raises(ValueError) as err:
            OperatingConditions(**{name: v}).validate()
        assert str(err.value).startswith(f"{name} = {v!r}") and str(err.value).endswith(text)
    unit = text.rsplit(" ", 1)[1]
    for v in ((0.0, -1.0) if name != "PR" else ()):
        with pytest.raises(ValueError) as err:
            OperatingConditions(**{name: v}).validate()
        assert str(err.value) == f"{name} = {v!r} {unit}: must be a finite number > 0"
    if name != "PR":                 # positive but below the range: the range is what is reported
        with pytest.raises(ValueError) as err:
            OperatingConditions(**{name: 0.5}).validate()
        assert str(err.value) == f"{name} = 0.5 {unit}: {text}"


def test_variability_limits_and_seed_type():
    Variability(cv_CA50=0.0, cv_IMEP=0.0, noise_CA50=0.0, noise_IMEP=0.0, seed=0).validate()
    Variability(seed=np.int64(3)).validate()
    for kw, text in ((dict(cv_CA50=-1e-12), "cv_CA50 = -1e-12 CAD: must be a finite number >= 0"),
                     (dict(noise_IMEP=-0.5), "noise_IMEP = -0.5 kPa: must be a finite number >= 0"),
                     (dict(cv_IMEP="a"), "cv_IMEP = 'a': must be a finite number"),
                     (dict(seed=True), "seed = True: must be an integer >= 0"),
                     (dict(seed=1.0), "seed = 1.0: must be an integer >= 0"),
                     (dict(seed=-1), "seed = -1: must be an integer >= 0")):
        with pytest.raises(ValueError) as err:
            Variability(**kw).validate()
        assert str(err.value) == text
    with pytest.raises(ValueError, match="must be OperatingConditions"):
        RCCIEngineModel(conditions={"PR": 20.0})
    with pytest.raises(ValueError, match="must be Variability"):
        RCCIEngineModel(variability=None)


def test_reset_step_and_state_restore():
    v = Variability(cv_CA50=2.0, cv_IMEP=25.0, seed=4)
    m = RCCIEngineModel(variability=v)
    first = [m.step(30.0, 21.0).CA50 for _ in range(3)]
    assert m.cycle == 3
    r = m.reset(SOI0, FQ0)                                       # the constructor's start
    assert m.cycle == 0 and m.T_res == r.T_res                   # reset: steady residual, cycle 0,
    assert [m.step(30.0, 21.0).CA50 for _ in range(3)] == first  # and the generator re-seeded
    state = m.get_state()
    assert set(state) == {"T_res", "cycle", "rng"} and state["cycle"] == 3
    ahead = m.step(30.0, 21.0)
    m.set_state(state)
    assert m.cycle == 3 and m.step(30.0, 21.0) == ahead
    # a state without the generator keeps the current one; the cycle defaults to 0
    m.set_state({"T_res": state["T_res"]})
    assert m.cycle == 0 and m.T_res == state["T_res"]
    for bad in (float("nan"), -1.0, 0.0, "hot"):
        with pytest.raises(ValueError, match="T_res"):
            m.set_state({"T_res": bad, "cycle": 1})
    assert m.T_res == state["T_res"]                             # a refused state changes nothing


def test_measurement_noise_is_the_seeded_normal_draw_added():
    """MODEL.md: CA50 = CA50_true + noise_CA50 z4, IMEP = IMEP_true + noise_IMEP z5, with z the cycle's
    five standard normal draws of numpy's default_rng(seed)."""
    m = RCCIEngineModel(variability=Variability(noise_CA50=0.5, noise_IMEP=7.0, seed=21))
    rng = np.random.default_rng(21)
    for _ in range(5):
        z = rng.standard_normal(5)
        r = m.step(35.0, 20.0)
        assert r.CA50 - r.CA50_true == pytest.approx(0.5 * z[3], abs=1e-12)
        assert r.IMEP - r.IMEP_true == pytest.approx(7.0 * z[4], abs=1e-9)


@pytest.mark.parametrize("name, unit", [("cv_CA50", "CAD"), ("cv_IMEP", "kPa"), ("noise_CA50", "CAD"),
                                        ("noise_IMEP", "kPa")])
def test_each_std_dev_must_be_non_negative(name, unit):
    Variability(**{name: 0.0}).validate()
    with pytest.raises(ValueError) as err:
        Variability(**{name: -1.0}).validate()
    assert str(err.value) == f"{name} = -1.0 {unit}: must be a finite number >= 0"


def test_set_state_messages_are_exact():
    m = RCCIEngineModel()
    m.set_state({"T_res": 0.5})                # any T_res > 0 K is a state (no range beyond that)
    assert m.T_res == 0.5
    for bad, text in ((float("nan"), "T_res = nan K: must be a finite number"),
                      (-1.0, "T_res = -1.0 K: must be a finite number > 0"),
                      ("hot", "T_res = 'hot': must be a finite number")):
        with pytest.raises(ValueError) as err:
            m.set_state({"T_res": bad})
        assert str(err.value) == text


def test_check_finite_without_a_unit():
    from fmu_plant.parameters import check_finite

    with pytest.raises(ValueError) as err:
        check_finite("x", -2.0, "", positive=True)
    assert str(err.value) == "x = -2.0: must be a finite number > 0"
    with pytest.raises(ValueError) as err:
        check_finite("x", 3.0, "", lo=0.0, hi=1.0)
    assert str(err.value) == "x = 3.0: must be within [0.0, 1.0]"


def test_corner_parameters_raise_no_numpy_runtime_warning():
    """At the corners of the parameter ranges (as the fuzzer sets them) the pressure solution and the wall
    heat may overflow; the result is then non-finite and refused by the FMU, without numpy warnings."""
    import warnings

    from fmu_plant.engine import OperatingConditions, RCCIEngineModel, Variability

    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        for conditions in (OperatingConditions(0.0, 600.0, 20.0, 300.0), OperatingConditions(0.0, 600.0, 20.0, 6000.0)):
            model = RCCIEngineModel(conditions, Variability())
            for soi, fq in ((0.0, 0.0), (0.0, 60.0), (90.0, 0.0), (90.0, 60.0), (40.0, 18.0)):
                model.step(soi, fq)


def test_wall_heat_never_exceeds_the_charges_energy_above_the_wall_at_slow_speed_and_low_intake_pressure():
    """300 rpm, 20 kPa intake: the steady state at (SOI0, FQ0) is rich and its fired trace loses much heat
    over the long cycle; an interval's wall heat is at most the gas's sensible energy above the wall
    temperature, so the pressure stays positive and every output finite."""
    m = RCCIEngineModel(OperatingConditions(PR=0.0, T_in=395.0, P_in=20.0, N_e=300.0))
    r = m.step(0.0, 0.0)
    for name, v in vars(r).items():
        assert math.isfinite(float(v)), (name, v)
    assert r.T_res > m.params.T_wall
    m.reset(SOI0, FQ0)
    tr = m.trace(SOI0, FQ0)
    assert tr["result"].ignited and np.all(np.isfinite(tr["T"]))
    assert np.all(tr["p"] > 0.0) and tr["T"][-1] >= m.params.T_wall * (1.0 - 1e-12)
