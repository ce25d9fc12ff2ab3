"""LinearModel (JSON I/O, validation), synthetic model and sliding-mode quantities (Eq. 3-16)."""
import json

import numpy as np
import pytest

from fmu_controller.linear_model import LinearModel, synthetic_rcci_model
from fmu_controller.sliding import SlidingDesign, u_eq, validate_beta


@pytest.fixture(scope="module")
def model():
    return synthetic_rcci_model()


def test_json_roundtrip_keeps_meta(model, tmp_path):
    p = tmp_path / "m.json"
    model.meta["fit"] = {"nrmse": [0.1, 0.2]}
    model.to_json(p)
    d = json.loads(p.read_text())
    assert d["states"] == ["CA50", "T_soc", "P_soc", "IMEP"]
    assert d["fit"] == {"nrmse": [0.1, 0.2]}
    m2 = LinearModel.from_json(p)
    for k in ("A", "B", "C", "x0", "u0"):
        np.testing.assert_array_equal(getattr(m2, k), getattr(model, k))
    assert m2.units == model.units and m2.meta["fit"] == {"nrmse": [0.1, 0.2]}
    assert m2.meta["source"] == "synthetic_rcci_model()"


@pytest.mark.parametrize("key,value,match", [
    ("A", [[1.0, 2.0]], "A must be square"),
    ("B", [[1.0, 2.0]], "B must have 4 rows"),
    ("C", [[1.0, 0.0]], "C must have 4 columns"),
    ("x0", [1.0, 2.0], "x0 must have 4 elements"),
    ("u0", [1.0, float("nan")], "u0 contains NaN"),
    ("A", [[float("inf")] * 4] * 4, "A contains NaN or inf"),
    ("states", ["a", "b"], "states must list 4 names"),
])
def test_validation_errors(model, tmp_path, key, value, match):
    d = model.to_dict()
    d[key] = value
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(d).replace("NaN", "NaN"))
    with pytest.raises(ValueError, match=match):
        LinearModel.from_json(p)


def test_missing_key_and_bad_json(model, tmp_path):
    d = model.to_dict()
    del d["B"]
    p = tmp_path / "m.json"
    p.write_text(json.dumps(d))
    with pytest.raises(ValueError, match="missing key"):
        LinearModel.from_json(p)
    p.write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        LinearModel.from_json(p)


def test_synthetic_model_is_realistic(model):
    ev = np.abs(np.linalg.eigvals(model.A))
    assert np.all((ev > 0.1) & (ev < 0.5))
    CB = model.C @ model.B
    np.testing.assert_allclose(CB, [[0.15, -0.3], [-1.5, 33.0]])
    assert abs(np.linalg.det(CB)) > 1.0
    np.testing.assert_allclose(model.y0, [7.0, 560.0])


def test_sliding_design_eq_7_to_16(model):
    beta = np.diag([-0.5, -0.3])
    d = SlidingDesign(model.A, model.B, model.C, beta)
    np.testing.assert_array_equal(d.G, model.C)
    np.testing.assert_array_equal(d.H_tilde, np.eye(2))
    GB = model.C @ model.B
    np.testing.assert_allclose(d.K, -np.linalg.solve(GB, model.C @ model.A + beta @ model.C))
    np.testing.assert_allclose(d.L, np.linalg.solve(GB, np.eye(2) + beta))
    np.testing.assert_allclose(d.A_eq[:4, :4], model.A + model.B @ d.K)
    np.testing.assert_allclose(d.A_eq[:4, 4:], model.B @ d.L)
    np.testing.assert_array_equal(d.A_eq[4:], np.hstack([np.zeros((2, 4)), np.eye(2)]))
    # closed loop: -beta on the sliding variable, the rest are the (stable) transmission zeros
    ev = np.linalg.eigvals(d.A_cl)
    for lam in (0.5, 0.3):       # eigenvalues -beta of s(k+1) = -beta s(k)
        assert np.min(np.abs(ev - lam)) < 1e-8
    assert d.rho_cl < 1
    rng = np.random.default_rng(0)
    for _ in range(20):
        x = rng.normal(size=4) * [1, 20, 50, 20]
        Hk, Hk1 = rng.normal(size=2) * [1, 20], rng.normal(size=2) * [1, 20]
        u = d.u_eq(x, Hk, Hk1)
        x1 = model.A @ x + model.B @ u
        xi = (model.C @ x1 - Hk1) + beta @ (model.C @ x - Hk)          # Eq. 5 with H(k), H(k+1)
        np.testing.assert_allclose(xi, 0, atol=1e-9)
        np.testing.assert_allclose(d.u_eq(x, Hk), d.K @ x + d.L @ Hk, atol=1e-12)
        np.testing.assert_allclose(u_eq(model.A, model.B, model.C, beta, x, Hk, Hk1), u)
    # steady state of the terminal law tracks y~
    yt = np.array([1.0, 30.0])
    np.testing.assert_allclose(model.C @ d.Mx @ yt, yt, atol=1e-9)


def test_beta_and_relative_degree_errors(model):
    with pytest.raises(ValueError, match="unit circle"):
        validate_beta([1.1, 0.0], 2)
    with pytest.raises(ValueError, match="unit circle"):
        SlidingDesign(model.A, model.B, model.C, [[0.0, 2.0], [-2.0, 0.0]])
    with pytest.raises(ValueError, match="finite"):
        validate_beta([np.nan, 0.0], 2)
    B = model.B.copy()
    B[0] = 0.0       # CA50 row of CB zero -> CB singular (relative degree > 1)
    with pytest.raises(ValueError, match="relative degree one"):
        SlidingDesign(model.A, B, model.C, [-0.5, -0.5])


def test_operating_point_output_is_the_fresh_controllers_initial_output():
    from fmu_controller.controller import ControllerSettings, CycleController, operating_point_output
    from fmu_controller.linear_model import LinearModel
    from pathlib import Path

    model = LinearModel.from_json(Path(__file__).resolve().parents[1] / "models" / "rcci_linear.json")
    for settings in (ControllerSettings(), ControllerSettings(FQ_min=19.5, SOI_max=35.0)):
        for law in ("pssc", "dsmc"):
            fresh = CycleController(model, settings, law=law).initial_output()
            cheap = operating_point_output(model, settings)
            for name in ("SOI", "FQ", "CA50_adm", "IMEP_adm", "T_soc_est", "P_soc_est"):
                assert getattr(cheap, name) == pytest.approx(getattr(fresh, name), abs=1e-12), (law, name)
            assert cheap.status == fresh.status, law


def test_beta_on_the_unit_circle_is_rejected_and_errors_name_it():
    """Schur means strictly inside: |eig| = 1 (dead-beat's opposite, a sliding variable that never
    decays) is rejected; the message names the parameter as given, default "beta"."""
    for on_circle in ([-1.0, 0.5], [0.0, 1.0], [[0.0, 1.0], [-1.0, 0.0]]):
        with pytest.raises(ValueError, match=r"^beta must have all eigenvalues strictly inside the unit circle"):
            validate_beta(on_circle, 2)
    with pytest.raises(ValueError, match=r"^beta must be 2x2"):
        validate_beta([[0.1, 0.2, 0.3]], 2)
    with pytest.raises(ValueError, match=r"^beta_CA50 must be finite"):
        validate_beta([np.inf], 1, name="beta_CA50")
    np.testing.assert_array_equal(validate_beta([-0.999, 0.0], 2), np.diag([-0.999, 0.0]))
    assert validate_beta(np.zeros((0, 0)), 0).shape == (0, 0)  # no outputs: nothing to check


def test_sliding_variables_and_the_functional_u_eq_on_a_non_minimum_phase_model():
    """s = G x - y~ (Eq. 8) and xi = s(k+1) + beta s(k) (Eq. 12), checked by hand on a 2-state model
    whose transmission zero (2) lies outside the unit circle: SlidingDesign refuses it unless told, and
    the functional u_eq (Eq. 7) still computes the law, which makes xi vanish."""
    A = np.array([[0.5, 0.0], [0.0, 0.2]])
    B = np.array([[1.0], [1.0]])
    C = np.array([[1.0, -1.2]])          # G(z) = 1/(z-0.5) - 1.2/(z-0.2): zero at z = 2
    with pytest.raises(ValueError, match="not minimum"):
        SlidingDesign(A, B, C, [-0.5])
    d = SlidingDesign(A, B, C, [-0.5], require_stable_zero_dynamics=False)
    assert d.rho_cl > 1.0
    x, yt, u = np.array([2.0, 1.0]), np.array([0.5]), np.array([0.25])
    np.testing.assert_allclose(d.s(x, yt), [2.0 - 1.2 - 0.5])
    x1 = A @ x + B @ u
    np.testing.assert_allclose(d.xi(x, u, yt), (C @ x1 - yt) - 0.5 * (C @ x - yt))
    ue = u_eq(A, B, C, [-0.5], x, yt)
    np.testing.assert_allclose(ue, d.u_eq(x, yt))
    np.testing.assert_allclose(d.xi(x, ue, yt), 0.0, atol=1e-12)


def test_design_refuses_non_square_io_and_an_ill_conditioned_CB(model):
    with pytest.raises(ValueError, match=r"as many outputs as inputs: C has shape \(1, 4\), expected \(2, 4\)"):
        SlidingDesign(model.A, model.B, model.C[:1], [-0.5])
    B = model.B.copy()
    B[0] *= 1e-14    # CB finite but cond ~2e16 > 1e12: numerically relative degree > 1 in CA50
    assert np.isfinite(np.linalg.cond(model.C @ B)) and np.linalg.cond(model.C @ B) > 1e12
    with pytest.raises(ValueError, match=r"^relative degree one required: G B = C B is singular \(cond = "):
        SlidingDesign(model.A, B, model.C, [-0.5, -0.5])
    # the threshold itself: cond(CB) = 1e12 exactly is accepted, 1e12 + 0.5 is not
    A = 0.5 * np.eye(2)
    SlidingDesign(A, np.diag([1.0, 1e-12]), np.eye(2), [-0.5, -0.5])
    with pytest.raises(ValueError, match="relative degree one required"):
        SlidingDesign(A, np.diag([1.0, 1.0 / (1e12 + 0.5)]), np.eye(2), [-0.5, -0.5])


def test_zero_dynamics_between_1_and_2_are_unstable():
    """A transmission zero at 1.5 (spectral radius of A + BK = 1.5): not minimum phase."""
    A, B, C = np.array([[0.5, 0.0], [0.0, 0.2]]), np.array([[1.0], [1.0]]), np.array([[1.0, -1.3]])
    with pytest.raises(ValueError) as err:
        SlidingDesign(A, B, C, [-0.5])
    assert str(err.value) == ("A + B K is not stable (spectral radius 1.5): the model is not minimum phase, "
                              "the DSMC/PSSC terminal law would be unstable")
    assert SlidingDesign(A, B, C, [-0.5], require_stable_zero_dynamics=False).rho_cl == pytest.approx(1.5)


def test_dsmc_control_is_eq_7_clipped_in_absolute_units(model):
    """DSMC built from the model alone (its own SlidingDesign): control(x, y_d, y_d_next) is Eq. 7 in
    absolute units, clipped to [u_min, u_max] with the saturation flag; the per-cycle vector and the
    preview term (GB)^-1 beta (H(k) - H(k+1)) agree with it; bounds are validated."""
    from fmu_controller.dsmc import DSMC

    beta = [-0.5, -0.3]
    d = DSMC(model, beta, [0.0, 0.0], [100.0, 100.0])
    ref = SlidingDesign(model.A, model.B, model.C, beta)
    assert d.model is model and np.allclose(d.design.K, ref.K)
    x = model.x0 + np.array([0.5, 10.0, -30.0, 5.0])
    yd, yn = model.y0 + [1.0, 20.0], model.y0 + [2.0, -10.0]
    u, sat = d.control(x, yd, yn)
    np.testing.assert_allclose(u, model.u0 + ref.u_eq(x - model.x0, yd - model.y0, yn - model.y0), atol=1e-12)
    assert not sat
    np.testing.assert_allclose(d.control(x, yd)[0], model.u0 + ref.u_eq(x - model.x0, yd - model.y0), atol=1e-12)
    assert d.nd == model.m                                          # preview length: one H(k) per output
    d.load_vectors(x - model.x0, yn - model.y0, delta=(yd - model.y0) - (yn - model.y0))
    v = np.full(2, np.nan)
    d.bind_vectors(v)                                               # binding copies the current vector
    np.testing.assert_allclose(v, u - model.u0, atol=1e-12)
    v[:] = 0.0
    d.load_vectors(x - model.x0, yn - model.y0, delta=(yd - model.y0) - (yn - model.y0))
    np.testing.assert_allclose(v, u - model.u0, atol=1e-12)       # and later vectors go into it
    assert d.vector is v                                            # ... which is the law's vector
    # bounds given as (1, m) rows are read as vectors; a design passed in is used as is
    u_row, _ = DSMC(model, beta, [[0.0, 0.0]], [[100.0, 100.0]]).control(x, yd, yn)
    assert u_row.shape == (2,)
    other = SlidingDesign(model.A, model.B, model.C, [-0.1, -0.1])
    np.testing.assert_allclose(DSMC(model, beta, [0.0, 0.0], [100.0, 100.0], design=other).control(x, yd)[0],
                               model.u0 + other.u_eq(x - model.x0, yd - model.y0), atol=1e-12)
    # bounds that cut the command: the first input above its max, the second below its min
    tight = DSMC(model, beta, [u[0] - 2.0, u[1] + 1.0], [u[0] - 1.0, u[1] + 2.0])
    uc, sat = tight.control(x, yd, yn)
    np.testing.assert_allclose(uc, [u[0] - 1.0, u[1] + 1.0])
    assert sat
    with pytest.raises(ValueError, match=r"^DSMC input bounds must be finite"):
        DSMC(model, beta, [0.0, -np.inf], [1.0, 1.0])
    with pytest.raises(ValueError, match=r"^DSMC: u_min > u_max"):
        DSMC(model, beta, [2.0, 0.0], [1.0, 1.0])
    DSMC(model, beta, [1.0, 1.0], [1.0, 1.0])                      # equal bounds: a fixed command
