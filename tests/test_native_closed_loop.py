"""Our native controllers (PSSC, DSMC, PSSC+) as the tools run them: in closed loop through the master, against
the Python controller FMUs.

Parity: SOI and FQ within 1e-6 and the same status every cycle (1e-6 is DAQP's primal tolerance, which both
controllers solve the QP to: see tests/test_native_controller.py). The controller is chosen as `run` chooses it
(:func:`cosim.tools.build.native_controller`: the variant a scenario asks for, fig3's FQ_min = 19, is built and
found again); the plant is the native engine. The whole matrix (every scenario of models/scenarios x PSSC, DSMC,
PSSC+ x FMI 2.0 and 3.0 x Gauss-Seidel and Jacobi x preview default and 0; the foreign engine of
tests/test_foreign_engine.py with controllers built on its identified model; 2,000 fuzz sequences, also under
ASan + UBSan) is behind ``slow``; the default suite runs a subset of each.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

import foreign_engine as fe
from native_fuzz import asan_environment, fuzz_native, sanitized_build, sanitizer_reports
from cosim.cli.main import main
from cosim.loop import master
from cosim.loop.results import read_results
from cosim.loop.scenario import Scenario, list_scenarios, load_map, load_scenario
from cosim.tools import build as build_mod
from cosim.tools import native_build as nb

NAMES = {"PSSC": "PSSC", "DSMC": "DSMC", "PSSC+": "PSSCplus"}
ATOL = 1e-6
ORDERS = ("gauss-seidel", "jacobi")
FAILED = 4 | 8 | 64  # FALLBACK_SHIFTED, FALLBACK_DSMC, INTERNAL_ERROR: the QP was not solved
SCENARIOS = [p.stem for p in list_scenarios()]


def native_controller(native_fmu_dir, label: str, scenario: Scenario, fmi: str):
    """The native controller `run` takes for ``scenario`` (a variant if it asks for one), in FMI ``fmi``."""
    chosen = build_mod.native_controller(NAMES[label], dict(scenario.controller), native_fmu_dir, echo=lambda _: None)
    return nb.native_paths(chosen.path.parent, NAMES[label])[fmi], chosen


def closed_loop(plant, controller, scenario, out, order="gauss-seidel", preview=None, cmap=None):
    r = master.run(plant, controller, scenario, out, order=order, preview=preview, cmap=cmap, progress=False)
    assert r.ok, r.error
    return read_results(r.csv)


def assert_parity(python, native, label: str) -> None:
    assert len(python) == len(native) > 0, label
    diff = [float(np.max(np.abs(python[u] - native[u]))) for u in ("SOI", "FQ")]
    print(f"\n{label}: max |SOI diff| {diff[0]:.1e} CAD, |FQ diff| {diff[1]:.1e} mg, statuses "
          f"{sorted({int(s) for s in native['status']})}")
    assert max(diff) <= ATOL, f"{label}: SOI/FQ differ by {diff}"
    assert python["status"].tolist() == native["status"].tolist(), f"{label}: status differs"


def check_parity(native_fmu_dir, built, tmp_path, scenario: str, label: str, fmi: str, order: str, preview):
    sc = load_scenario(scenario)
    plant = nb.native_paths(native_fmu_dir / "native")["2"]
    native, _ = native_controller(native_fmu_dir, label, sc, fmi)
    python = closed_loop(plant, built(NAMES[label]), sc, tmp_path / "python", order, preview)
    assert_parity(python, closed_loop(plant, native, sc, tmp_path / "native", order, preview),
                  f"{scenario} {label} FMI {fmi}.0 {order} preview {preview}")


@pytest.mark.parametrize("scenario, label, fmi, order, preview", [
    ("fig2", "PSSC", "2", "gauss-seidel", None), ("fig2", "DSMC", "2", "gauss-seidel", None),
    ("fig2", "PSSC+", "2", "gauss-seidel", None), ("fig3", "PSSC", "3", "jacobi", 0),
    ("fig5b", "PSSC+", "3", "jacobi", None)])
def test_the_native_controller_commands_what_the_python_one_does(native_fmu_dir, built, tmp_path, scenario, label,
                                                                  fmi, order, preview):
    check_parity(native_fmu_dir, built, tmp_path, scenario, label, fmi, order, preview)


@pytest.mark.slow
@pytest.mark.parametrize("preview", [None, 0])
@pytest.mark.parametrize("order", ORDERS)
@pytest.mark.parametrize("fmi", ["2", "3"])
@pytest.mark.parametrize("label", list(NAMES))
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_parity_on_every_scenario_order_preview_and_fmi_version(native_fmu_dir, built, tmp_path, scenario, label,
                                                                 fmi, order, preview):
    check_parity(native_fmu_dir, built, tmp_path, scenario, label, fmi, order, preview)


def test_a_scenario_asking_for_a_design_parameter_gets_its_variant_once(native_fmu_dir):
    """fig3's FQ_min = 19 is fixed at build: the variant with it is built under native/variants/<key>, its
    constant is 19, a second call finds it; fig2 (FQ_min = 15, the default) takes the default FMU."""
    from fmpy import read_model_description

    _, first = native_controller(native_fmu_dir, "PSSC", load_scenario("fig3"), "2")
    _, again = native_controller(native_fmu_dir, "PSSC", load_scenario("fig3"), "2")
    assert first.variant["parameters"] == {"FQ_min": 19.0} and again.path == first.path
    assert first.path.parent.name == first.variant["key"] and first.path.parent.parent.name == build_mod.VARIANTS
    assert again.variant["built_now"] is False
    assert first.variant["build_command"] == "rcci-cosim build --native --set controller.FQ_min=19.0"
    fq_min = {v.name: v for v in read_model_description(str(first.path)).modelVariables}["FQ_min"]
    assert (fq_min.variability, float(fq_min.start)) == ("constant", 19.0)
    assert nb.native_paths(first.path.parent, "PSSC")["3"].is_file()
    default = build_mod.native_controller("PSSC", dict(load_scenario("fig2").controller), native_fmu_dir)
    assert default.variant is None and default.path == nb.native_paths(native_fmu_dir / "native", "PSSC")["2"]


def test_a_setting_the_native_law_lacks_is_refused_naming_the_python_fmus(tmp_path):
    with pytest.raises(ValueError, match=r"native PSSC: .*socp.*Python only.*RCCI_FMUS=python"):
        build_mod.native_controller("PSSC", {"objective": "socp"}, tmp_path)
    assert not (tmp_path / "native").exists()  # refused before anything is built


# -- feasibility --------------------------------------------------------------------------------------------
def random_inadmissible(cycles: int, seed: int = 5) -> Scenario:
    """Targets that change every 7 cycles to random points, most far outside what the engine can reach."""
    rng = np.random.default_rng(seed)
    starts = range(1, cycles + 1, 7)
    return Scenario("random_inadmissible", cycles, {
        "CA50": [(k, float(rng.uniform(-30.0, 40.0))) for k in starts],
        "IMEP": [(k, float(rng.uniform(100.0, 1500.0))) for k in starts]})


@pytest.mark.parametrize("label", ["PSSC", "PSSC+"])
def test_1000_random_cycles_with_inadmissible_targets_stay_feasible_inside_the_box(native_fmu_dir, tmp_path, label):
    sc = random_inadmissible(1000)
    ctrl, _ = native_controller(native_fmu_dir, label, sc, "2")
    plant = nb.native_paths(native_fmu_dir / "native")["2"]
    r = master.run(plant, ctrl, sc, tmp_path, progress=False)
    rows, bounds = read_results(r.csv), r.bounds
    assert r.ok and len(rows) == 1000
    assert not [k for k, s in zip(rows["cycle"], rows["status"]) if int(s) & FAILED]
    outside = np.abs(rows["CA50_ref"] - rows["CA50_adm"]) + np.abs(rows["IMEP_ref"] - rows["IMEP_adm"]) > 1e-6
    assert outside.mean() > 0.5  # most targets were inadmissible: the admissible reference differs
    for u in ("SOI", "FQ"):
        assert rows[u].min() >= bounds[f"{u}_min"] - 1e-9 and rows[u].max() <= bounds[f"{u}_max"] + 1e-9, u


# -- regress against the Python baseline ----------------------------------------------------------------------
def test_regress_against_the_reference_passes_with_the_native_controllers(native_fmu_dir, tmp_path, monkeypatch,
                                                                           capsys):
    """models/reference was recorded with the pythonfmu FMUs; `regress` takes our native FMUs (RCCI_FMUS=native),
    fig3 with its FQ_min = 19 variant, and every run stays inside its band."""
    monkeypatch.setenv(build_mod.FMUS_ENV, "native")
    assert main(["regress", "--baseline", "models/reference", "--fmus", str(native_fmu_dir), "--report",
                 str(tmp_path / "report")]) == 0
    out = capsys.readouterr().out
    assert "PASS: 12 of 12 runs" in out and f"{build_mod.VARIANTS}/" in out
    meta = json.loads((tmp_path / "report" / "runs" / "fig3" / "PSSC" / "PSSC.json").read_text())
    assert meta["fmus"]["controller"]["variant"]["parameters"] == {"FQ_min": 19.0}
    assert meta["fmus"]["controller"]["generationTool"] == "rcci-cosim native build"


def test_run_uses_the_variant_of_its_scenario_and_records_it(native_fmu_dir, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv(build_mod.FMUS_ENV, "native")
    monkeypatch.setattr(build_mod, "DEFAULT_OUT", native_fmu_dir)
    assert main(["run", "fig3", "--cycles", "5", "--out", str(tmp_path)]) == 0
    assert "PSSC: variant " in capsys.readouterr().out
    meta = json.loads((tmp_path / "PSSC.json").read_text())
    variant = meta["fmus"]["controller"]["variant"]
    assert variant["parameters"] == {"FQ_min": 19.0} and variant["key"] in meta["fmus"]["controller"]["path"]
    assert meta["fmus"]["plant"]["generationTool"] == "rcci-cosim native build"


def test_a_run_of_a_native_controller_file_records_the_parameters_it_fixed_at_build(native_fmu_dir, tmp_path,
                                                                                     monkeypatch):
    """--controller FILE: no variant to name the design, so the metadata lists the FMU's constants that stand for
    contract parameters (every fixed parameter but the per-state process_std[j]), apart from the ones set."""
    from cosim.loop.contract import CONTROLLER

    monkeypatch.setenv(build_mod.FMUS_ENV, "native")
    monkeypatch.setattr(build_mod, "DEFAULT_OUT", native_fmu_dir)
    for version, path in nb.native_paths(native_fmu_dir / "native", "PSSC").items():
        out = tmp_path / version
        assert main(["run", "fig2", "--controller", str(path), "--cycles", "3", "--out", str(out)]) == 0
        meta = json.loads((out / "PSSC.json").read_text())
        fixed, ports = meta["parameters"]["controller_fixed"], {p.name for p in CONTROLLER if p.causality == "parameter"}
        assert set(fixed) == nb.fixed_parameters("PSSC") & ports and "variant" not in meta["fmus"]["controller"]
        assert (fixed["objective"], fixed["solver"], fixed["offset_free"]) == ("qp", "daqp", False)
        assert not set(fixed) & set(meta["parameters"]["controller"])


def test_a_campaign_grid_over_a_design_parameter_runs_one_variant_per_value(native_fmu_dir, tmp_path, monkeypatch):
    from cosim.tools import campaign

    monkeypatch.setenv(build_mod.FMUS_ENV, "native")
    path = tmp_path / "grid.toml"
    path.write_text('name = "fq"\nscenarios = ["fig2"]\ncontrollers = ["PSSC"]\nseeds = { from = 1, count = 1 }\n'
                    'cycles = 5\n[grid]\n"controller.FQ_min" = [15.0, 19.0]\n')
    out = tmp_path / "out"
    assert campaign.run_campaign(path, out, workers=1, figures=False, fmus_dir=native_fmu_dir) == 0
    jobs = campaign.expand(campaign.load_campaign(path), native_fmu_dir)
    metas = [json.loads(campaign.job_csv(out, j).with_suffix(".json").read_text()) for j in jobs]
    assert [m["fmus"]["controller"].get("variant", {}).get("parameters") for m in metas] == [None, {"FQ_min": 19.0}]
    assert metas[0]["fmus"]["controller"]["path"] == str(nb.native_paths(native_fmu_dir / "native", "PSSC")["2"])
    assert metas[1]["fmus"]["controller"]["path"] != metas[0]["fmus"]["controller"]["path"]


# -- the foreign engine, with controllers built on its identified model ---------------------------------------
FOREIGN_STEP = Scenario("foreign_step", 60, {"CA50": [(1, 12.0), (16, 10.0), (31, 13.0), (46, 11.0)],
                                             "IMEP": [(1, 800.0), (16, 850.0), (31, 760.0), (46, 820.0)]},
                        operating={"N_e": 1500.0})


@pytest.fixture(scope="module")
def foreign(tmp_path_factory, native_fmu_dir):
    """The foreign engine FMU, its map, and the controllers built on its identified model (`linearize`): by
    label and FMI version ("python": `build --model`; "2", "3": `build --model --native`)."""
    work = tmp_path_factory.mktemp("foreign")
    fe.write_map(work)
    engine = fe.build(work / "engine", "2.0")
    model = work / "foreign.json"
    assert main(["linearize", "--plant", str(engine), "--map", str(work / "foreign_map.toml"), "--out",
                 str(model)]) == 0
    python = build_mod.build_for_model(model, work / "python")
    controllers = {(label, "python"): path for label, path in zip(NAMES, python)}
    for label, name in NAMES.items():
        for version, path in nb.native_paths(work / "native", name).items():
            controllers[label, version] = nb.build_native(name, version, path, targets=("linux",), model=model,
                                                          echo=lambda _: None)
    return engine, load_map(work / "foreign_map.toml"), controllers


def check_foreign_parity(foreign, tmp_path, label: str, fmi: str, order: str, preview) -> None:
    engine, cmap, ctrl = foreign
    python = closed_loop(engine, ctrl[label, "python"], FOREIGN_STEP, tmp_path / "python", order, preview, cmap)
    native = closed_loop(engine, ctrl[label, fmi], FOREIGN_STEP, tmp_path / "native", order, preview, cmap)
    assert_parity(python, native, f"foreign engine, {label} FMI {fmi}.0 {order} preview {preview}")
    assert np.isnan(native["T_soc_est"]).all()  # an ARX model: no physical estimate, as the Python FMU


def test_on_the_foreign_engine_the_native_pssc_commands_what_the_python_one_does(foreign, tmp_path):
    check_foreign_parity(foreign, tmp_path, "PSSC", "2", "gauss-seidel", None)


@pytest.mark.slow
@pytest.mark.parametrize("preview", [None, 0])
@pytest.mark.parametrize("order", ORDERS)
@pytest.mark.parametrize("fmi", ["2", "3"])
@pytest.mark.parametrize("label", list(NAMES))
def test_foreign_engine_parity_every_controller_order_preview_and_fmi_version(foreign, tmp_path, label, fmi,
                                                                               order, preview):
    check_foreign_parity(foreign, tmp_path, label, fmi, order, preview)


# -- fuzzing, also under AddressSanitizer + UBSan -----------------------------------------------------------
@pytest.fixture(scope="module")
def sanitized_pssc(native_fmu_dir, tmp_path_factory):
    return sanitized_build("PSSC", tmp_path_factory.mktemp("asan_pssc"))


def test_fuzz_of_the_native_pssc_finds_nothing(native_fmu_dir, tmp_path):
    fuzz_native(nb.native_paths(native_fmu_dir / "native", "PSSC")["2"], 100, tmp_path)


def test_fuzz_of_the_native_pssc_under_sanitizers_finds_nothing(sanitized_pssc, tmp_path, monkeypatch):
    asan_environment(monkeypatch)
    fuzz_native(sanitized_pssc, 50, tmp_path)
    assert not sanitizer_reports(tmp_path / "PSSC-worker.log")


@pytest.mark.slow
@pytest.mark.parametrize("label", list(NAMES))
def test_fuzz_2000_sequences_of_each_native_controller(native_fmu_dir, tmp_path, label):
    fuzz_native(nb.native_paths(native_fmu_dir / "native", NAMES[label])["2"], 2000, tmp_path)


@pytest.mark.slow
def test_fuzz_2000_sequences_of_the_native_pssc_under_sanitizers(sanitized_pssc, tmp_path, monkeypatch):
    asan_environment(monkeypatch)
    fuzz_native(sanitized_pssc, 2000, tmp_path)
    assert not sanitizer_reports(tmp_path / "PSSC-worker.log")
