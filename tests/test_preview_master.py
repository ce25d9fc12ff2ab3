"""The master's side of the reference preview: the plan finds the controller's preview inputs,
fills them from the scenario's targets (the last held past the end), sets ``preview`` to the horizon
unless the scenario, --set or --preview does; a controller without preview inputs runs unchanged;
with constant targets preview changes nothing in the CSV."""
from __future__ import annotations

import json
from pathlib import Path

import pytest
from fmpy.util import read_csv

from cosim.loop import master, plan
from cosim.cli.main import main
from cosim.fmi.fmu_io import FMUError
from cosim.loop.scenario import load_scenario

FMU_SOURCES = Path(__file__).parent / "fmus"


@pytest.fixture(scope="module")
def test_fmus(tmp_path_factory):
    from pythonfmu.builder import FmuBuilder

    out = tmp_path_factory.mktemp("preview_fmus")
    return {key: Path(FmuBuilder.build_FMU(FMU_SOURCES / script, dest=out))
            for key, script in (("identity", "cosimtest_identity_plant.py"), ("counter", "cosimtest_counter_ctrl.py"),
                                ("preview", "cosimtest_preview_ctrl.py"))}


@pytest.fixture
def steps(tmp_path):
    path = tmp_path / "steps.toml"
    path.write_text("cycles = 8\n[targets]\nCA50 = [[1, 1.0], [4, 2.0]]\nIMEP = [[1, 600.0], [5, 500.0], [9, 450.0]]\n")
    return load_scenario(path)


def test_master_fills_the_preview_from_the_targets_holding_the_last(test_fmus, steps, tmp_path):
    """SOI(k+1) = IMEP target of cycle k+1+3 as the master wrote it; the scenario's 9th cycle (450) is
    previewed and held past the end; FQ carries preview = min(N, P) = 2."""
    r = master.run(test_fmus["identity"], test_fmus["preview"], steps, tmp_path)
    data = read_csv(str(r.csv))
    imep = [600.0] * 4 + [500.0] * 4 + [450.0] * 20          # targets of cycles 1, 2, ...
    assert list(data["SOI"]) == [0.0] + [imep[k + 3] for k in range(1, 8)]
    ca50 = [1.0] * 3 + [2.0] * 20
    assert list(data["FQ"]) == [0.0] + [ca50[k + 1] + 2000.0 for k in range(1, 8)]
    assert json.loads(r.meta.read_text())["parameters"]["controller"]["preview"] == 2


def test_preview_precedence_and_errors(test_fmus, steps, tmp_path):
    p = plan.make_plan(test_fmus["identity"], test_fmus["preview"], steps)
    assert p.preview_cycles == 3 and p.controller_parameters["preview"] == 2
    assert len(p.targets["IMEP"]) == 8 + 1 + 3
    p = plan.make_plan(test_fmus["identity"], test_fmus["preview"], steps, overrides={"controller": {"preview": 1}})
    assert p.controller_parameters["preview"] == 1
    assert plan.make_plan(test_fmus["identity"], test_fmus["preview"], steps, preview=0).controller_parameters["preview"] == 0
    with pytest.raises(ValueError, match="both given"):
        plan.make_plan(test_fmus["identity"], test_fmus["preview"], steps, preview=1,
                       overrides={"controller": {"preview": 1}})
    third = plan.make_plan(test_fmus["identity"], test_fmus["counter"], steps)
    assert third.preview_cycles == 0 and "preview" not in third.controller_parameters
    assert third.preview_inputs == []
    with pytest.raises(FMUError, match="no parameter 'preview'"):
        plan.make_plan(test_fmus["identity"], test_fmus["counter"], steps, preview=2)


def test_our_controllers_get_their_horizon_as_preview(built, plant_fmu, steps):
    for name in ("PSSC", "DSMC", "PSSCplus"):
        p = plan.make_plan(plant_fmu, built(name), steps)
        assert p.preview_cycles == 10
        assert p.controller_parameters["preview"] == 5                       # N = 5
        assert plan.make_plan(plant_fmu, built(name), steps,
                              overrides={"controller": {"N": 3}}).controller_parameters["preview"] == 3


def test_constant_targets_preview_on_and_off_identical_csv(built, plant_fmu, tmp_path):
    sc_path = tmp_path / "const.toml"
    sc_path.write_text("cycles = 30\nseed = 3\n[targets]\nCA50 = [[1, 7.0]]\nIMEP = [[1, 620.0]]\n"
                       "[plant]\ncv_CA50 = 1.0\ncv_IMEP = 10.0\n")
    sc = load_scenario(sc_path)
    for name in ("PSSC", "DSMC", "PSSCplus"):
        a = master.run(plant_fmu, built(name), sc, tmp_path / "on", preview=10)
        b = master.run(plant_fmu, built(name), sc, tmp_path / "off", preview=0)
        assert a.csv.read_bytes() == b.csv.read_bytes(), name


def test_preview_changes_a_run_with_steps_and_cli_flag(built, plant_fmu, tmp_path, capsys):
    """Not vacuous: with target steps, --preview 0 and the default (N) differ for the DSMC (Eq. 7's H(k))."""
    assert main(["run", "fig4a", "--controller", "DSMC", "--cycles", "30", "--preview", "0",
                 "--out", str(tmp_path / "p0")]) == 0
    assert main(["run", "fig4a", "--controller", "DSMC", "--cycles", "30", "--out", str(tmp_path / "pN")]) == 0
    assert (tmp_path / "p0" / "DSMC.csv").read_bytes() != (tmp_path / "pN" / "DSMC.csv").read_bytes()
    assert main(["run", "fig4a", "--controller", "DSMC", "--cycles", "3", "--preview", "11",
                 "--out", str(tmp_path / "bad")]) == 2
    assert "preview" in capsys.readouterr().err


def test_export_ssp_binds_the_preview_inputs_to_the_constant_targets(built, plant_fmu, tmp_path):
    import zipfile

    from cosim.tools import ssp

    out = ssp.export(plant_fmu, built("PSSC"), load_scenario("fig4a"), tmp_path / "loop.ssp", cycles=5)
    ssd = zipfile.ZipFile(out.path if hasattr(out, "path") else tmp_path / "loop.ssp").read("SystemStructure.ssd").decode()
    assert 'name="IMEP_ref_preview[10]"' in ssd and 'name="CA50_ref_preview[1]"' in ssd
    assert 'name="preview"' in ssd


def test_controller_fmus_declare_preview_weights_filter_and_the_pssc_plus_preset(built):
    from fmpy import read_model_description

    from fmu_controller.psscplus_fmu import PSSC_PLUS

    for name in ("PSSC", "DSMC", "PSSCplus"):
        md = read_model_description(str(built(name)))
        assert md.variableNamingConvention == "structured"
        v = {x.name: x for x in md.modelVariables}
        for j in (1, 10):
            assert v[f"CA50_ref_preview[{j}]"].causality == "input" and v[f"CA50_ref_preview[{j}]"].unit == "CAD"
            assert v[f"IMEP_ref_preview[{j}]"].unit == "kPa"
        assert "CA50_ref_preview[11]" not in v
        for p in ("xi_weight_CA50", "offset_weight_IMEP", "track_weight_CA50", "meas_std_IMEP", "process_std_CA50",
                  "dist_std_IMEP", "preview", "move_weight_SOI", "move_weight_FQ"):
            assert v[p].causality == "parameter"
        expected = PSSC_PLUS if name == "PSSCplus" else {"preview": 0, "track_weight_CA50": 0.0, "move_weight_SOI": 0.0,
                                                      "move_weight_FQ": 0.0, "offset_free": False}
        for p, value in expected.items():
            start = v[p].start
            assert (str(start).lower() == str(value).lower()) if isinstance(value, bool) else float(start) == value


def test_eq20_as_printed_is_selectable_through_the_fmu(built, plant_fmu, tmp_path):
    """objective = socp with unit weights through FMU parameters: the FMU's commands are the algorithm's
    with those settings (the algorithm is checked against an independent Eq. 20 in test_controller_preview)."""
    import numpy as np

    from fmu_controller.controller import ControllerSettings, CycleController
    from fmu_controller.linear_model import LinearModel
    from cosim.loop.results import read_results

    unit = {"objective": "socp", "solver": "clarabel", "xi_weight_CA50": 1.0, "xi_weight_IMEP": 1.0,
            "offset_weight_CA50": 1.0, "offset_weight_IMEP": 1.0}
    sc = load_scenario("fig3")
    r = master.run(plant_fmu, built("PSSC"), sc, tmp_path, cycles=12, overrides={"controller": unit}, preview=0)
    data = read_results(r.csv)
    model = LinearModel.from_json(Path(__file__).resolve().parents[1] / "fmu_controller" / "data" / "rcci_linear.json")
    ctrl = CycleController(model, ControllerSettings(FQ_min=19.0, **unit))
    targets = sc.target_table(12)
    for k in range(11):   # the command for cycle k+2 from the measurement of cycle k+1
        o = ctrl.step(data["CA50"][k], data["IMEP"][k], targets["CA50"][k + 1], targets["IMEP"][k + 1])
        assert abs(o.SOI - data["SOI"][k + 1]) < 1e-6 and abs(o.FQ - data["FQ"][k + 1]) < 1e-6
    default = master.run(plant_fmu, built("PSSC"), sc, tmp_path / "d", cycles=12, preview=0)
    assert not np.array_equal(read_results(default.csv)["FQ"], data["FQ"])       # the weights matter here
