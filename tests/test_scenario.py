"""Scenario files, connection maps, --set overrides and the cycle clock's speed (cosim/loop/scenario.py).

Each rejection is one line naming the file and what to write instead (checked
word for word here: the message is the user interface); each accepted file
gives exactly the values written.
"""
from __future__ import annotations

import math
from pathlib import Path

import pytest

from cosim.loop import scenario as S
from cosim.loop.scenario import Link, Scenario, ScenarioError

REPO_SCENARIOS = Path(__file__).resolve().parents[1] / "models" / "scenarios"
TARGETS = "[targets]\nCA50 = [[1, 7.0]]\nIMEP = [[1, 600.0]]\n"


def _file(tmp_path, text, name="s.toml"):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def _rejects(path, message):
    with pytest.raises(ScenarioError) as info:
        S.load_scenario(path)
    assert str(info.value) == message
    return info.value


def test_a_full_scenario_file(tmp_path):
    path = _file(tmp_path, 'name = "step"\ndescription = """\n  two levels\n"""\ncycles = 4\nseed = 0\n'
                           'order = "jacobi"\n[operating]\nPR = 20.0\nN_e = 1200.0\n'
                           '[targets]\nCA50 = [[1, 8], [3, 4.5]]\nIMEP = [[1, 650.0], [2, 600.0], [4, 700.0]]\n'
                           '[plant]\ncv_CA50 = 2.0\n[controller]\nFQ_min = 19.0\n')
    sc = S.load_scenario(path)
    assert sc == Scenario(name="step", cycles=4, targets={"CA50": [(1, 8.0), (3, 4.5)],
                                                          "IMEP": [(1, 650.0), (2, 600.0), (4, 700.0)]},
                          description="two levels", seed=0, order="jacobi", operating={"PR": 20.0, "N_e": 1200.0},
                          plant={"cv_CA50": 2.0}, controller={"FQ_min": 19.0}, path=path)
    assert all(type(v) is float for _, v in sc.targets["CA50"]) and type(sc.targets["CA50"][0][0]) is int
    assert [sc.target("CA50", k) for k in range(1, 7)] == [8.0, 8.0, 4.5, 4.5, 4.5, 4.5]
    assert [sc.target("IMEP", k) for k in (0, 1, 2, 3, 4, 99)] == [650.0, 650.0, 600.0, 600.0, 700.0, 700.0]
    assert sc.target_table() == {"CA50": [8.0, 8.0, 4.5, 4.5, 4.5], "IMEP": [650.0, 600.0, 600.0, 700.0, 700.0]}
    assert sc.target_table(1) == {"CA50": [8.0, 8.0], "IMEP": [650.0, 600.0]}
    assert type(Scenario("x", 1, {"CA50": [(1, 3)]}).target("CA50", 1)) is float


def test_defaults_of_a_minimal_scenario(tmp_path):
    sc = S.load_scenario(_file(tmp_path, "cycles = 2\n" + TARGETS, "minimal.toml"))
    assert (sc.name, sc.description, sc.seed, sc.order, sc.operating, sc.plant, sc.controller) == \
        ("minimal", "", None, None, {}, {}, {})
    bare = Scenario("x", 1, {})
    assert (bare.description, bare.seed, bare.order, bare.operating, bare.plant, bare.controller, bare.path) == \
        ("", None, None, {}, {}, {}, None)
    assert S.load_scenario(_file(tmp_path, "name = 5\ndescription = 6\ncycles = 1\n" + TARGETS)).name == "5"


@pytest.mark.parametrize("text, message", [
    ("cycles = 1\nfoo = 1\nbar = 2\n" + TARGETS,
     "unknown key(s) bar, foo; known: controller, cycles, description, name, operating, order, plant, seed, targets"),
    ("cycles = 0\n" + TARGETS, "cycles = 0: must be an integer >= 1"),
    ("cycles = true\n" + TARGETS, "cycles = True: must be an integer >= 1"),
    ("cycles = 2.0\n" + TARGETS, "cycles = 2.0: must be an integer >= 1"),
    (TARGETS, "cycles = None: must be an integer >= 1"),
    ("cycles = 1\ntargets = 3\n", "targets = 3: must be a table [targets] of NAME = [[from_cycle, value], ...]"),
    ("cycles = 1\n", "[targets] needs CA50 = [[from_cycle, value], ...]"),
    ("cycles = 1\n[targets]\nCA50 = [[1, 7.0]]\n", "[targets] needs IMEP = [[from_cycle, value], ...]"),
    ("cycles = 1\n[targets]\nCA50 = [[1.0, 7.0]]\nIMEP = [[1, 600.0]]\n",
     "targets.CA50 = [[1.0, 7.0]]: must be [[from_cycle, value], ...] with integer cycles and finite values"),
    ("cycles = 1\n[targets]\nCA50 = [[true, 7.0]]\nIMEP = [[1, 600.0]]\n",
     "targets.CA50 = [[True, 7.0]]: must be [[from_cycle, value], ...] with integer cycles and finite values"),
    ("cycles = 1\n[targets]\nCA50 = [[1, 7.0]]\nIMEP = [[1, nan]]\n",
     "targets.IMEP = [[1, nan]]: must be [[from_cycle, value], ...] with integer cycles and finite values"),
    ("cycles = 1\n[targets]\nCA50 = [[1, 7.0]]\nIMEP = [[1, \"a\"]]\n",
     "targets.IMEP = [[1, 'a']]: must be [[from_cycle, value], ...] with integer cycles and finite values"),
    ("cycles = 1\n[targets]\nCA50 = [[1, 7.0, 3]]\nIMEP = [[1, 600.0]]\n",
     "targets.CA50 = [[1, 7.0, 3]]: must be [[from_cycle, value], ...] with integer cycles and finite values"),
    ("cycles = 1\n[targets]\nCA50 = 5\nIMEP = [[1, 600.0]]\n",
     "targets.CA50 = 5: must be [[from_cycle, value], ...] with integer cycles and finite values"),
    ("cycles = 1\n[targets]\nCA50 = []\nIMEP = [[1, 600.0]]\n",
     "targets.CA50: the first segment must start at cycle 1 and the start cycles must increase"),
    ("cycles = 1\n[targets]\nCA50 = [[2, 7.0]]\nIMEP = [[1, 600.0]]\n",
     "targets.CA50: the first segment must start at cycle 1 and the start cycles must increase"),
    ("cycles = 1\n[targets]\nCA50 = [[1, 7.0], [3, 1.0], [2, 1.0]]\nIMEP = [[1, 600.0]]\n",
     "targets.CA50: the first segment must start at cycle 1 and the start cycles must increase"),
    ("cycles = 1\n[targets]\nCA50 = [[1, 7.0]]\nIMEP = [[1, 600.0], [1, 500.0]]\n",
     "targets.IMEP: the first segment must start at cycle 1 and the start cycles must increase"),
    ("cycles = 1\n[targets]\nCA50 = [[1, 7.0]]\nIMEP = [[1, 600.0]]\nSOC = [[1, 0.0]]\nB = 1\n",
     "unknown target(s) B, SOC; known: CA50, IMEP"),
    ("cycles = 1\nseed = -1\n" + TARGETS, "seed = -1: must be an integer >= 0"),
    ("cycles = 1\nseed = false\n" + TARGETS, "seed = False: must be an integer >= 0"),
    ("cycles = 1\nseed = 1.5\n" + TARGETS, "seed = 1.5: must be an integer >= 0"),
    ("cycles = 1\noperating = 3\n" + TARGETS, "[operating] must be a table of NAME = value"),
    ("cycles = 1\nplant = [1]\n" + TARGETS, "[plant] must be a table of NAME = value"),
    ("cycles = 1\ncontroller = \"x\"\n" + TARGETS, "[controller] must be a table of NAME = value"),
    ('"a\\nb" = 1\ncycles = 1\n' + TARGETS, "unknown key(s) 'a\\nb'; known: controller, cycles, description, name, "
                                            "operating, order, plant, seed, targets"),
    ('"x\\ny" = 1\nb = 2\ncycles = 1\n' + TARGETS, "unknown key(s) b, 'x\\ny'; known: controller, cycles, description, "
                                                 "name, operating, order, plant, seed, targets"),
    ("cycles = [1\n", None),
])
def test_each_mistake_is_one_line_naming_the_file(tmp_path, text, message):
    path = _file(tmp_path, text)
    if message is None:  # TOML syntax: the parser's own words after ours
        with pytest.raises(ScenarioError, match=rf"^{path}: not valid TOML: Unclosed array") as info:
            S.load_scenario(path)
        assert "\n" not in str(info.value)
        return
    _rejects(path, f"{path}: {message}")


def test_seed_zero_and_large_cycles_are_fine(tmp_path):
    sc = S.load_scenario(_file(tmp_path, "cycles = 1\nseed = 0\n" + TARGETS))
    assert sc.seed == 0 and sc.cycles == 1
    assert S.load_scenario(_file(tmp_path, "cycles = 100000\nseed = 4294967296\n" + TARGETS)).seed == 2 ** 32


def test_unreadable_files(tmp_path):
    missing = tmp_path / "none.toml"
    _rejects(missing, f"{missing}: no such file")
    folder = tmp_path / "dir.toml"
    folder.mkdir()
    _rejects(folder, f"{folder}: no such file")
    binary = tmp_path / "bin.toml"
    binary.write_bytes(b"cycles = 1\n\x80\n")
    with pytest.raises(ScenarioError, match=rf"^{binary}: not valid TOML: .*utf-8"):
        S.load_scenario(binary)
    with pytest.raises(ScenarioError, match=rf"^{binary}: not valid TOML: "):
        S.load_map(binary)


def test_find_scenario_by_name_or_path(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # no models/scenarios here: the checkout's
    assert S.find_scenario("fig2") == REPO_SCENARIOS / "fig2.toml"
    assert S.load_scenario("fig3").name == "fig3"
    assert [p.name for p in S.list_scenarios()] == ["fig2.toml", "fig3.toml", "fig4a.toml", "fig4b.toml",
                                                    "fig5a.toml", "fig5b.toml"]
    assert S.find_scenario("other.toml") == Path("other.toml")  # a .toml path, even if missing
    plain = _file(tmp_path, "cycles = 1\n" + TARGETS, "plain")
    assert S.find_scenario(str(plain)) == plain  # an existing file without the suffix
    with pytest.raises(ScenarioError) as info:
        S.find_scenario("fig9")
    assert str(info.value) == (f"no scenario 'fig9' (known in {REPO_SCENARIOS}: fig2, fig3, fig4a, fig4b, "
                               "fig5a, fig5b)")
    # a working folder with its own models/scenarios wins
    local = tmp_path / "models" / "scenarios"
    local.mkdir(parents=True)
    with pytest.raises(ScenarioError) as info:
        S.find_scenario("fig2")
    assert str(info.value) == f"no scenario 'fig2' (known in {S.SCENARIO_DIR}: none)"
    _file(local, "cycles = 1\n" + TARGETS, "mine.toml")
    assert S.find_scenario("mine") == S.SCENARIO_DIR / "mine.toml" and S.list_scenarios() == [
        S.SCENARIO_DIR / "mine.toml"]
    # the checkout's folder is used only if it exists (an installed package without the checkout)
    monkeypatch.setattr(S, "_REPO_SCENARIOS", tmp_path / "no_such")
    (local / "mine.toml").unlink()
    local.rmdir()
    with pytest.raises(ScenarioError) as info:
        S.find_scenario("fig2")
    assert str(info.value) == f"no scenario 'fig2' (known in {S.SCENARIO_DIR}: none)" and S.list_scenarios() == []


# -- connection map ------------------------------------------------------------------------------------
def test_a_map_file(tmp_path):
    path = _file(tmp_path, '[plant]\nCA50 = "ca50_deg"\nIMEP = { name = "imep_bar", scale = 100 }\n'
                           'FQ = { name = "fuel", offset = -1.5 }\nSOI = { name = "soi" }\n'
                           '[controller]\nSOI = { name = 7, scale = 1.0, offset = 0.0 }\n', "map.toml")
    links = S.load_map(path)
    assert links == {"plant": {"CA50": Link("ca50_deg"), "IMEP": Link("imep_bar", 100.0),
                               "FQ": Link("fuel", 1.0, -1.5), "SOI": Link("soi")},
                     "controller": {"SOI": Link("7")}}
    assert [links["plant"][k].explicit for k in ("CA50", "IMEP", "FQ", "SOI")] == [None, True, True, False]
    assert links["controller"]["SOI"].explicit is True  # written, though the identity: overrides the units
    assert type(links["plant"]["IMEP"].scale) is float
    assert S.load_map(_file(tmp_path, "", "empty.toml")) == {}
    assert S.load_map(str(path)) == links  # a str path as well


@pytest.mark.parametrize("text, message", [
    ("[plant]\n[other]\n[zz]\n", "unknown table(s) other, zz; use [plant] and [controller]"),
    ("plant = 3\n", "plant = 3: must be a table [plant] of contract name = FMU name"),
    ("[plant]\nCA50 = 3\n", "plant.CA50 = 3: must be a variable name or { name = \"...\", scale = 1.0, offset = 0.0 } or { name = \"...\", unit = \"...\" }"),
    ("[plant]\nCA50 = { scale = 2.0 }\n",
     "plant.CA50 = {'scale': 2.0}: must be a variable name or { name = \"...\", scale = 1.0, offset = 0.0 } or { name = \"...\", unit = \"...\" }"),
    ("[controller]\nCA50 = { name = \"a\", gain = 2.0 }\n",
     "controller.CA50 = {'name': 'a', 'gain': 2.0}: must be a variable name or "
     "{ name = \"...\", scale = 1.0, offset = 0.0 } or { name = \"...\", unit = \"...\" }"),
    ("[plant]\nCA50 = { name = \"a\", scale = \"x\" }\n", "plant.CA50: scale and offset must be numbers"),
    ("[plant]\nCA50 = { name = \"a\", offset = [1] }\n", "plant.CA50: scale and offset must be numbers"),
    ("[plant]\nCA50 = { name = \"a\", scale = 0.0 }\n", "plant.CA50: scale must be finite and non-zero, offset finite"),
    ("[plant]\nCA50 = { name = \"a\", scale = inf }\n", "plant.CA50: scale must be finite and non-zero, offset finite"),
    ("[plant]\nCA50 = { name = \"a\", offset = nan }\n", "plant.CA50: scale must be finite and non-zero, offset finite"),
    ("[plant]\nIMEP = { name = \"a\", unit = 3 }\n", "plant.IMEP: unit = 3: must be a unit name, e.g. \"bar\""),
    ('[plant]\n"a\\tb" = 3\n', "plant.'a\\tb' = 3: must be a variable name or "
                               "{ name = \"...\", scale = 1.0, offset = 0.0 } or { name = \"...\", unit = \"...\" }"),
])
def test_each_map_mistake_is_one_line(tmp_path, text, message):
    path = _file(tmp_path, text, "map.toml")
    with pytest.raises(ScenarioError) as info:
        S.load_map(path)
    assert str(info.value) == f"{path}: {message}"


def test_link_conversions():
    link = Link("x", 4.0, 1.0)
    assert link.to_contract(2) == 9.0 and link.to_fmu(9) == 2.0 and not link.identity
    assert Link("x", 1.0, 2.0).to_contract(1.0) == 3.0 and Link("x", 1.0, 2.0).to_fmu(3.0) == 1.0
    assert Link("x", 2.0).to_contract(1.5) == 3.0 and not Link("x", 1.0, 2.0).identity
    assert not Link("x", 2.0).identity and Link("x").identity and Link("x", 1, 0).identity
    same = object()
    assert Link("x").to_contract(same) is same and Link("x").to_fmu(same) is same  # passed through untouched
    assert Link("x", 2.0).to_contract("1.5") == 3.0 and Link("x", 2.0).to_fmu("3") == 1.5
    assert Link("x", 1.0, 0.0, explicit=True) == Link("x")  # explicit is not part of equality
    with pytest.raises(AttributeError):
        link.name = "y"  # frozen


def test_parse_overrides():
    assert S.parse_overrides(None) == {"plant": {}, "controller": {}}
    assert S.parse_overrides([" plant.cv_CA50 = 2 ", "controller.FQ_min=19", "plant.cv_CA50=3",
                              "controller.solver=a=b", "plant.body.x=1"]) == {
        "plant": {"cv_CA50": "3", "body.x": "1"}, "controller": {"FQ_min": "19", "solver": "a=b"}}
    for bad in ("cv_CA50=2", "engine.x=1", "plant.=1", "=1"):
        with pytest.raises(ScenarioError) as info:
            S.parse_overrides([bad])
        assert str(info.value) == f"--set {bad!r}: expected plant.NAME=VALUE or controller.NAME=VALUE"
    with pytest.raises(ScenarioError) as info:  # `--set plant.cv_CA50 2`: the value went elsewhere
        S.parse_overrides(["plant.cv_CA50"])
    assert str(info.value) == ("--set 'plant.cv_CA50': expected plant.NAME=VALUE or controller.NAME=VALUE "
                               "(one word: plant.cv_CA50=VALUE, no space before the value)")


def test_merge_later_wins():
    assert S.merge() == {}
    assert S.merge({"a": 1, "b": 2}, {"b": 3}, {"c": 4}) == {"a": 1, "b": 3, "c": 4}
    first = {"a": 1}
    S.merge(first, {"a": 2})
    assert first == {"a": 1}


def test_engine_speed_order_and_checks():
    sc = Scenario("x", 1, {}, operating={"N_e": 1500.0})
    assert S.engine_speed(1200.0, 900.0, sc) == 1200.0
    assert S.engine_speed(None, 900.0, sc) == 900.0
    assert S.engine_speed(None, None, sc) == 1500.0
    assert S.engine_speed(None, None, Scenario("x", 1, {})) == S.DEFAULT_N_E == 1000.0
    assert S.engine_speed(None, None) == 1000.0 and S.engine_speed(0.5, None) == 0.5
    assert S.engine_speed("1300", None) == 1300.0 and type(S.engine_speed(1300, None)) is float
    assert S.engine_speed(None, None, Scenario("x", 1, {}, operating={"N_e": "800"})) == 800.0
    for bad, text in ((0.0, "N_e = 0.0 rpm: must be a finite number > 0"),
                      (-5, "N_e = -5.0 rpm: must be a finite number > 0"),
                      (math.inf, "N_e = inf rpm: must be a finite number > 0"),
                      (math.nan, "N_e = nan rpm: must be a finite number > 0"),
                      ("fast", "N_e = 'fast' rpm: must be a number"), ([1], "N_e = [1] rpm: must be a number")):
        with pytest.raises(ValueError) as info:
            S.engine_speed(bad, 1000.0, sc)
        assert str(info.value) == text


def test_controller_values_complete_n_e_and_delay_cycles():
    sc = Scenario("x", 1, {}, controller={"FQ_min": 19.0})
    none = {"controller": {}}
    assert S.controller_values(sc, none, False, 1500.0) == {"FQ_min": 19.0}
    assert S.controller_values(sc, {}, True, 1500.0) == {"FQ_min": 19.0, "N_e": 1500.0}
    assert S.controller_values(sc, none, True, 1500.0, controller_has_delay=True, loop_delay=2) == \
        {"FQ_min": 19.0, "N_e": 1500.0, "delay_cycles": 2}
    assert S.controller_values(sc, none, False, 1500.0, controller_has_delay=True) == \
        {"FQ_min": 19.0, "delay_cycles": 1}
    assert type(S.controller_values(sc, none, False, 1.0, controller_has_delay=True, loop_delay=2.0)
                ["delay_cycles"]) is int
    assert S.controller_values(sc, none, False, 1.0, loop_delay=2) == {"FQ_min": 19.0}
    # the scenario's or an override's own value is kept (the override is applied later, by the plan)
    own = Scenario("x", 1, {}, controller={"N_e": 900.0, "delay_cycles": 1})
    assert S.controller_values(own, none, True, 1500.0, controller_has_delay=True, loop_delay=2) == \
        {"N_e": 900.0, "delay_cycles": 1}
    given = {"controller": {"N_e": "900", "delay_cycles": "1"}}
    assert S.controller_values(sc, given, True, 1500.0, controller_has_delay=True, loop_delay=2) == {"FQ_min": 19.0}
    values = S.controller_values(sc, none, True, 1500.0)
    values["x"] = 1
    assert sc.controller == {"FQ_min": 19.0}  # a copy


def test_fig2_description_names_the_segment_the_plant_cannot_reach():
    """fig2's 9 CAD at 690 kPa (cycles 51-75) is out of reach inside the input box (SOI 20-60 CAD, FQ 15-24
    mg): at the FQ that gives 690 kPa, CA50 rises with SOI and stays below 9 CAD up to SOI 60."""
    from fmu_plant.engine import RCCIEngineModel

    sc = S.load_scenario("fig2")
    assert "all targets admissible" not in sc.description
    assert "9 CAD at 690 kPa, cycles 51-75, is not reachable" in sc.description
    assert (sc.target("CA50", 51), sc.target("IMEP", 51), sc.target("CA50", 76)) == (9.0, 690.0, 6.0)
    engine = RCCIEngineModel()

    def ca50_at_690(soi):
        lo, hi = 15.0, 24.0
        for _ in range(25):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if engine.steady_state(soi, mid).IMEP < 690.0 else (lo, mid)
        return engine.steady_state(soi, 0.5 * (lo + hi)).CA50

    ca50 = [ca50_at_690(soi) for soi in (20.0, 40.0, 60.0)]
    assert ca50 == sorted(ca50) and ca50[-1] < 9.0 - 0.5, ca50
