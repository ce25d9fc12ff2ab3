"""Property-based tests (hypothesis) where a property is the specification.

Profiles (tests/conftest.py): ``ci`` (default: few examples, derandomized, so every run draws the
same examples) and ``thorough`` (many more, random): ``HYPOTHESIS_PROFILE=thorough python -m pytest
tests/test_properties.py``.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import assume, example, given, note, settings
from hypothesis import strategies as st

from cosim.loop.scenario import Link, ScenarioError, load_map, load_scenario
from fmu_controller.pssc import PSSC
from fmu_plant.engine import FQ_LIMITS, SOI_LIMITS, OperatingConditions, RCCIEngineModel

TOL = 1e-7


def budget(n: int):
    """``n`` examples under the ci profile (25 by default), scaled with the loaded profile's count."""
    return settings(max_examples=max(1, round(n * settings.default.max_examples / 25)))


class Setup:
    """The synthetic RCCI model with the default bounds, beta and lam (conftest's ``pssc_base``),
    deviation variables; PSSCs with unit weights."""

    def __init__(self, base):
        self.model = m = base.model
        self.design, self.T = base.design, base.T
        self.ylo, self.yhi = base.y_lo - m.y0, base.y_hi - m.y0
        self.ulo, self.uhi = base.u_lo - m.u0, base.u_hi - m.u0
        self.centre, _ = self.T.chebyshev_center()
        self._pssc = {}

    def pssc(self, N: int) -> PSSC:
        if N not in self._pssc:
            self._pssc[N] = PSSC(self.design, self.T, N, self.ulo, self.uhi, self.ylo, self.yhi)
        return self._pssc[N]

    def point_in_T(self, direction, fraction) -> np.ndarray:
        """The point a ``fraction`` of the way from T's Chebyshev centre to its boundary along ``direction``."""
        d = np.asarray(direction, float)
        a = self.T.F @ d
        slack = self.T.f - self.T.F @ self.centre
        reach = np.min(slack[a > 1e-12] / a[a > 1e-12])
        return self.centre + fraction * reach * d


@pytest.fixture(scope="module")
def s(pssc_base):
    return Setup(pssc_base)


directions = st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6).filter(
    lambda v: math.fsum(x * x for x in v) > 1e-4)
fractions = st.floats(0.0, 1.0)
# targets over and beyond the output box (inadmissible ones included), absolute units
targets = st.tuples(st.floats(-15.0, 40.0), st.floats(0.0, 1500.0))


# -- terminal set (Eq. 17) ---------------------------------------------------------------------------
@given(direction=directions, fraction=fractions)
def test_T_is_invariant_and_admissible(s, direction, fraction):
    """Any w in T: A_eq^k w stays in T and in W_eq (outputs and terminal-law inputs in their boxes)."""
    w = s.point_in_T(direction, fraction)
    assert s.T.max_violation(w) <= 1e-9
    for _ in range(30):
        assert s.T.W_eq.max_violation(w) <= 1e-8 * max(1.0, np.abs(w).max())
        w = s.design.A_eq @ w
        assert s.T.max_violation(w) <= 1e-8 * max(1.0, np.abs(w).max())


# -- PSSC (Eq. 20) -----------------------------------------------------------------------------------
@budget(15)
@given(direction=directions, fraction=fractions, N=st.integers(1, 8),
       plan=st.lists(targets, min_size=4, max_size=4))
def test_pssc_is_recursively_feasible(s, direction, fraction, N, plan):
    """From any x with [x; y~] in T for some y~, the PSSC is feasible; applying its first move on the
    design model keeps it feasible, whatever the (admissible or not) targets; inputs stay in the box."""
    m = s.model
    x = s.point_in_T(direction, fraction)[:m.n]
    P = s.pssc(N)
    for yd in plan:
        r = P.solve(x, np.asarray(yd) - m.y0)
        assert r.ok, r.message
        assert np.all(r.u >= s.ulo - TOL) and np.all(r.u <= s.uhi + TOL)
        assert np.all(r.U >= s.ulo - TOL) and np.all(r.U <= s.uhi + TOL)
        x = m.A @ x + m.B @ r.u
        y = m.C @ x
        assert np.all(y >= s.ylo - 1e-6) and np.all(y <= s.yhi + 1e-6)


@budget(20)
@given(N=st.integers(1, 8), yt=st.tuples(st.floats(-2.0, 2.0), st.floats(-60.0, 60.0)),
       dx=st.tuples(*[st.floats(-1.0, 1.0)] * 4), dy=st.tuples(st.floats(-0.5, 0.5), st.floats(-10.0, 10.0)))
def test_pssc_equals_dsmc_where_nothing_binds(s, N, yt, dx, dy):
    """For any N: if the DSMC's N-step trajectory towards an admissible y_d keeps every input and output
    strictly inside its box and ends strictly inside T, the PSSC's first move is the DSMC's (Eq. 7)."""
    m, d = s.model, s.design
    x0 = d.Mx @ np.asarray(yt) + np.asarray(dx) * [0.3, 3.0, 10.0, 3.0]
    yd = np.asarray(yt) + np.asarray(dy)
    assume(s.T.steady_state.max_violation(yd) < -1e-6)         # y_d admissible
    x, margin = x0, np.inf
    for _ in range(N):
        u = d.u_eq(x, yd, yd)
        margin = min(margin, np.min(u - s.ulo), np.min(s.uhi - u))
        x = m.A @ x + m.B @ u
        margin = min(margin, np.min(m.C @ x - s.ylo), np.min(s.yhi - m.C @ x))
    margin = min(margin, -s.T.max_violation(np.r_[x, yd]))
    assume(margin > 1e-6)
    r = s.pssc(N).solve(x0, yd)
    assert r.ok, r.message
    note(f"N={N}, margin={margin:.3g}")
    np.testing.assert_allclose(r.u, d.u_eq(x0, yd, yd), atol=1e-6, rtol=0)
    np.testing.assert_allclose(r.y_tilde, yd, atol=1e-6, rtol=0)


# -- connection map (cosim.loop.scenario.Link) ------------------------------------------------------------
finite = st.floats(allow_nan=False, allow_infinity=False, min_value=-1e12, max_value=1e12)
scales = finite.filter(lambda v: abs(v) >= 1e-6)


@given(scale=scales, offset=finite, value=finite)
def test_link_scale_offset_round_trip(scale, offset, value):
    """contract = scale * fmu + offset and back, to rounding; the identity link passes values through."""
    link = Link("x", scale, offset)
    fmu = link.to_fmu(value)
    back = link.to_contract(fmu)
    assert back == pytest.approx(value, rel=1e-9, abs=1e-9 * (abs(offset) + abs(value) + 1.0))
    assert link.to_fmu(link.to_contract(value)) == pytest.approx(
        value, rel=1e-9, abs=1e-9 * (abs(offset) / abs(scale) + abs(value) + 1.0))
    assert link.identity == (scale == 1.0 and offset == 0.0)
    assert Link("x").to_contract(value) == value and Link("x").to_fmu(value) == value


@given(scale=scales, offset=finite)
def test_map_file_round_trip(tmp_path_factory, scale, offset):
    """A map file's {name, scale, offset} comes back as the Link written (explicit: it overrides the unit
    conversion); a plain rename is a Link that leaves the conversion to the units."""
    path = tmp_path_factory.mktemp("map") / "map.toml"
    path.write_text(f'[plant]\nIMEP = {{ name = "imep_bar", scale = {scale!r}, offset = {offset!r} }}\n'
                    '[controller]\nSOI = "soi_cmd"\n')
    links = load_map(path)
    assert links["plant"]["IMEP"] == Link("imep_bar", scale, offset, explicit=True)
    assert links["controller"]["SOI"] == Link("soi_cmd")


# -- scenario parsing: rejects or accepts, never crashes ----------------------------------------------
def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False).replace("\x7f", "\\u007f")
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    return "{" + ", ".join(f"{json.dumps(k)} = {toml_value(x)}" for k, x in v.items()) + "}"


scalars = (st.booleans() | st.integers(-2**63, 2**63 - 1) | st.integers(-3, 200) | st.floats()
           | st.text(max_size=8))
values = st.recursive(scalars, lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=6), c,
                                                                                   max_size=3), max_leaves=12)
segment_lists = st.lists(st.lists(st.integers(-2, 60) | st.floats(), min_size=0, max_size=3), max_size=4)
sections = st.fixed_dictionaries({}, optional={
    "name": values, "description": values, "cycles": st.integers(-2, 10**6) | values, "seed": values,
    "order": values, "operating": values, "plant": values, "controller": values,
    "targets": st.fixed_dictionaries({}, optional={"CA50": segment_lists | values, "IMEP": segment_lists | values})
    | values,
    "extra_key": values,
})


def check_scenario_file(path):
    try:
        sc = load_scenario(path)
    except ScenarioError as exc:
        assert str(path) in str(exc) and "\n" not in str(exc)
        return None
    # accepted: what the master relies on holds
    assert isinstance(sc.cycles, int) and sc.cycles >= 1
    for name in ("CA50", "IMEP"):
        starts = [k for k, _ in sc.targets[name]]
        assert starts[0] == 1 and starts == sorted(set(starts))
        assert all(math.isfinite(v) for _, v in sc.targets[name])
        assert math.isfinite(sc.target(name, sc.cycles + 1))
    assert sc.seed is None or (isinstance(sc.seed, int) and sc.seed >= 0)
    assert all(isinstance(t, dict) for t in (sc.operating, sc.plant, sc.controller))
    return sc


@budget(60)
@given(data=sections)
@example(data={"cycles": 1, "targets": False})       # found by hypothesis: crashed with a TypeError
def test_scenario_parsing_rejects_or_accepts_never_crashes(tmp_path_factory, data):
    path = tmp_path_factory.mktemp("sc") / "s.toml"
    path.write_text("".join(f"{json.dumps(k)} = {toml_value(v)}\n" for k, v in data.items()), encoding="utf-8")
    check_scenario_file(path)


@given(raw=st.binary(max_size=64) | st.text(max_size=64).map(lambda t: t.encode("utf-8")))
@example(raw=b"\x80")                                # found by hypothesis: UnicodeDecodeError
def test_scenario_parsing_of_arbitrary_bytes(tmp_path_factory, raw):
    path = tmp_path_factory.mktemp("sc") / "s.toml"
    path.write_bytes(raw)
    check_scenario_file(path)


link_specs = values | st.fixed_dictionaries({"name": values}, optional={"scale": values, "offset": values})
maps = st.dictionaries(st.sampled_from(["plant", "controller", "other"]) | st.text(max_size=5),
                       st.dictionaries(st.sampled_from(["CA50", "IMEP", "SOI", "FQ"]), link_specs, max_size=3)
                       | values, max_size=3)


@budget(40)
@given(data=maps)
@example(data={"\n": {}})          # found by hypothesis: the key's line break split the one-line error
def test_map_parsing_rejects_or_accepts_never_crashes(tmp_path_factory, data):
    path = tmp_path_factory.mktemp("map") / "m.toml"
    path.write_text("".join(f"{json.dumps(k)} = {toml_value(v)}\n" for k, v in data.items()), encoding="utf-8")
    try:
        links = load_map(path)
    except ScenarioError as exc:
        assert str(path) in str(exc) and "\n" not in str(exc)
        return
    assert set(links) <= {"plant", "controller"}
    for table in links.values():
        for link in table.values():
            assert isinstance(link.name, str) and math.isfinite(link.scale) and link.scale != 0.0
            assert math.isfinite(link.offset)


def test_a_valid_scenario_is_accepted(tmp_path):
    """The checker above accepts what it should (so the properties are not vacuous)."""
    path = tmp_path / "ok.toml"
    path.write_text("cycles = 3\norder = \"jacobi\"\n[targets]\nCA50 = [[1, 7.0], [2, 8.0]]\nIMEP = [[1, 600.0]]\n")
    sc = check_scenario_file(path)
    assert sc is not None and sc.target_table() == {"CA50": [7.0, 8.0, 8.0, 8.0], "IMEP": [600.0] * 4}


# -- the plant's physics ------------------------------------------------------------------------------
@budget(10)
@given(PR=st.floats(0.0, 100.0), T_in=st.floats(200.0, 600.0), P_in=st.floats(20.0, 400.0),
       N_e=st.floats(300.0, 6000.0),
       inputs=st.lists(st.tuples(st.floats(*SOI_LIMITS), st.floats(*FQ_LIMITS)), min_size=1, max_size=6))
def test_plant_outputs_are_finite_for_any_inputs_in_its_box(PR, T_in, P_in, N_e, inputs):
    """Any operating condition and any input sequence inside the box: every output is a finite number
    (a misfire is an outcome, not a NaN); CA50 lies between IVC and EVO (MODEL.md: capped at EVO)."""
    model = RCCIEngineModel(OperatingConditions(PR=PR, T_in=T_in, P_in=P_in, N_e=N_e))
    ivc, evo = model.params.theta_ivc, model.params.theta_evo
    for soi, fq in inputs:
        r = model.step(soi, fq)
        for name, v in vars(r).items():
            assert math.isfinite(float(v)), (name, v, soi, fq)
        assert ivc <= r.CA50 <= evo and -1000.0 < r.IMEP < 5000.0, r
        assert r.T_res > 0.0 and (r.SOI, r.FQ) == (soi, fq)
