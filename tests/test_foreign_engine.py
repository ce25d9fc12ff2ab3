"""Bring your own engine: a C engine FMU, not ours, through the CLI as a user types it.

The engine (tests/foreign_engine.py) has its own names, units deg and bar
without UnitDefinitions, another operating point and gains, cycle-to-cycle
coupling and only CA50/IMEP as outputs. With a map of plain renames:
validate -> linearize (black-box ARX) -> build --model -> run, FMI 2.0 and
its FMI 3.0 twin; platform and source-FMU handling; scenario keys a
third-party controller lacks.
"""
from __future__ import annotations

import json
import math
import zipfile

import numpy as np
import pytest
from fmpy.util import read_csv

import foreign_engine as fe
from cfmu import Var, build_fmu, compiler
from cosim.cli.main import main

pytestmark = pytest.mark.skipif(compiler() is None, reason="no C compiler")

# a step scenario inside the engine's reachable range (the built PSSC's box: SOI 7-43 deg, FQ 24-36 mg)
STEP = """name = "foreign_step"
cycles = 60
[operating]
N_e = 1500.0
[targets]
CA50 = [[1, 12.0], [16, 10.0], [31, 13.0], [46, 11.0]]
IMEP = [[1, 800.0], [16, 850.0], [31, 760.0], [46, 820.0]]
"""


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    d = tmp_path_factory.mktemp("foreign")
    (d / "step.toml").write_text(STEP)
    fe.write_map(d)
    return d


@pytest.fixture(scope="module")
def engines(work):
    return {v: fe.build(work / f"fmi{v[0]}", v) for v in ("2.0", "3.0")}


@pytest.fixture(scope="module")
def designed(work, engines):
    """linearize --map, then build --model (the acceptance chain), once for the module."""
    model = work / "foreign.json"
    assert main(["linearize", "--plant", str(engines["2.0"]), "--map", str(work / "foreign_map.toml"),
                 "--out", str(model)]) == 0
    assert main(["build", "--model", str(model), "--out", str(work / "ctl")]) == 0
    return model, work / "ctl" / "PSSC.fmu", work / "ctl" / "DSMC.fmu"


def _run(work, plant, controller, out, *extra):
    args = ["run", str(work / "step.toml"), "--plant", str(plant), "--map", str(work / "foreign_map.toml"),
            "--out", str(out), *extra]
    if controller is not None:
        args += ["--controller", str(controller)]
    assert main(args) == 0
    return read_csv(str(next(out.glob("*.csv")) if controller is None else out / "PSSC.csv")), \
        json.loads((out / "PSSC.json").read_text())


def _errors(rows):
    return (float(np.mean(np.abs(rows["CA50"] - rows["CA50_ref"]))),
            float(np.mean(np.abs(rows["IMEP"] - rows["IMEP_ref"]))))


def test_validate_with_a_map_of_plain_renames_passes(work, engines, capsys):
    for fmu in engines.values():
        assert main(["validate", str(fmu), "--map", str(work / "foreign_map.toml")]) == 0
        out = capsys.readouterr().out
        assert "0 problem(s)" in out and "unit conversion: IMEP [kPa] = 100 * FMU [bar] (by unit meaning)" in out
        assert 'note: fmpy: The unit "deg" of variable "soi_deg"' in out  # undefined, read by meaning


def test_linearize_identifies_a_black_box_model(designed, engines):
    model = json.loads(designed[0].read_text())
    assert model["physical_states"] is False and model["states"][:2] == ["CA50", "IMEP"]
    assert model["analysis"]["rank_CB"] == 2 and model["analysis"]["spectral_radius"] < 1.0
    plant = model["plant"]
    assert plant["model_name"] == "ForeignEngine" and plant["fmi_version"] == "2.0"
    assert plant["guid"] and len(plant["sha256"]) == 64 and plant["map"]["IMEP"]["name"] == "imep_bar"
    assert plant["unit_conversions"]["IMEP"]["scale"] == 100.0
    assert model["u0"] == [25.0, 30.0] and np.allclose(np.array(model["C"]) @ model["x0"], [12.0, 800.0])
    fit = model["fit"]
    assert fit["free_run_nrmse"]["CA50"] < 0.05 and fit["free_run_nrmse"]["IMEP"] < 0.05, fit
    assert len(model["identification"]["order_selection"]) == 9


def test_identified_model_reproduces_the_plant_on_fresh_excitation(designed, engines, work):
    """Fed with new excitation data (another seed), the model's free run matches the plant to the accuracy
    linearize reported on its held-out data."""
    from cosim.tools import linearize as lin
    from fmu_controller.linear_model import LinearModel
    from cosim.loop.scenario import load_map

    lm = LinearModel.from_json(designed[0])
    side = lin.plant_side(engines["2.0"], load_map(work / "foreign_map.toml")["plant"])
    u = lin.excitation(400, lm.u0, np.array([6.0, 2.0]), seed=7)
    y0, y = lin.collect(side, u, lm.u0, 40, None, lin.OUTPUTS)
    x = lm.x0 - lm.x0  # settled: every lag at the operating point
    sim = []
    for row in u:  # the row applied in the next cycle produces that cycle's outputs
        x = lm.A @ x + lm.B @ (row - lm.u0)
        sim.append(lm.C @ x + lm.y0)
    err = np.sqrt(np.mean((y - np.array(sim)) ** 2, axis=0))
    print(f"fresh excitation (seed 7, 400 cycles): free-run RMSE CA50 {err[0]:.3g} CAD, IMEP {err[1]:.3g} kPa")
    reported = json.loads(designed[0].read_text())["fit"]["free_run_rmse"]
    assert err[0] <= 2 * reported["CA50"] + 1e-6 and err[1] <= 2 * reported["IMEP"] + 0.2, (err, reported)


def test_build_model_pssc_tracks_the_foreign_engine(designed, engines, work, built, capsys):
    _, pssc, dsmc = designed
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu

    for fmu in (pssc, dsmc):
        assert validate_fmu(str(fmu)) == []
        md = read_model_description(str(fmu))
        assert "design model foreign.json identified from the engine FMU ForeignEngine" in md.description
    # feedback alone (no target preview), then as run does by default (preview = the horizon)
    blind, _ = _run(work, engines["2.0"], pssc, work / "built_blind", "--preview", "0")
    b_ca50, b_imep = _errors(blind)
    print(f"built PSSC on the foreign engine, no preview: CA50 mean |error| {b_ca50:.3f} CAD, IMEP {b_imep:.2f} kPa")
    assert b_ca50 < 0.5 and b_imep < 15.0, (b_ca50, b_imep)
    rows, meta = _run(work, engines["2.0"], pssc, work / "built")
    ca50, imep = _errors(rows)
    print(f"built PSSC on the foreign engine: CA50 mean |error| {ca50:.3f} CAD, IMEP {imep:.2f} kPa")
    assert ca50 < 0.5 and imep < 15.0, (ca50, imep)
    assert all(int(s) & (4 | 8 | 64) == 0 for s in rows["status"])  # no solver failure / fallback
    box = json.loads(designed[0].read_text())["design"]["input_box"]
    assert box == {"SOI": [7.0, 43.0], "FQ": [24.0, 36.0]}  # u0 +- 3 x the excitation amplitude
    assert rows["SOI"].min() >= box["SOI"][0] and rows["SOI"].max() <= box["SOI"][1]
    assert rows["FQ"].min() >= box["FQ"][0] and rows["FQ"].max() <= box["FQ"][1]
    assert np.isnan(rows["T_soc_est"]).all() and np.isnan(rows["P_soc_est"]).all()  # no physical estimate
    conv = meta["fmus"]["plant"]["unit_conversions"]
    assert conv["IMEP"] == {"fmu_unit": "bar", "contract_unit": "kPa", "scale": 100.0, "offset": 0.0, "by": "units"}
    assert meta["h"] == pytest.approx(0.08) and meta["fmus"]["plant"]["binary"]["compiled_from_sources"] is False
    # our PSSC (designed on models/rcci_linear.json) on the same engine and scenario: worse. In its own
    # process: pythonfmu FMUs sharing a script name share its first-loaded module (docs: Isolation and the job runner)
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-m", "cosim", "run", str(work / "step.toml"), "--plant",
                           str(engines["2.0"]), "--map", str(work / "foreign_map.toml"), "--controller", str(built("PSSC")),
                           "--out", str(work / "ours")],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    o_ca50, o_imep = _errors(read_csv(str(work / "ours" / "PSSC.csv")))
    print(f"our rcci_linear.json PSSC on the foreign engine: CA50 {o_ca50:.3f} CAD, IMEP {o_imep:.2f} kPa")
    assert o_ca50 > 2 * b_ca50 and o_imep > 2 * b_imep


def test_fmi3_twin_gives_the_fmi2_trajectory(designed, engines, work):
    a, _ = _run(work, engines["2.0"], designed[1], work / "twin2")
    b, meta = _run(work, engines["3.0"], designed[1], work / "twin3")
    assert meta["fmus"]["plant"]["fmiVersion"] == "3.0"
    for name in a.dtype.names:
        x, y = a[name].astype(float), b[name].astype(float)
        assert np.array_equal(np.isnan(x), np.isnan(y)), name
        ok = ~np.isnan(x)
        assert np.max(np.abs(x[ok] - y[ok]), initial=0.0) <= 1e-9, name


def test_fmi3_twin_with_contract_names_runs_with_our_pssc(work, capsys):
    """No map at all: an FMI 3.0 engine named like the contract, units deg/bar converted by meaning."""
    fmu = fe.build(work / "named3", "3.0", contract_names=True)
    assert main(["run", str(work / "step.toml"), "--plant", str(fmu), "--out", str(work / "named3" / "run"),
                 "--cycles", "5"]) == 0
    meta = json.loads((work / "named3" / "run" / "PSSC.json").read_text())
    assert meta["fmus"]["plant"]["unit_conversions"]["IMEP"]["scale"] == 100.0
    assert main(["export-ssp", str(work / "step.toml"), "--plant", str(fmu), "--out", str(work / "x.ssp")]) == 2
    err = capsys.readouterr().err
    assert "FMI 3.0: the SSP 1.0 export takes FMI 2.0 components only" in err and "Traceback" not in err


def _one_line_exit_2(argv, capsys, *texts):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    for text in texts:
        assert text in err, err


def test_windows_only_fmu_is_refused_naming_its_platforms(work, capsys):
    fmu = fe.build(work / "win", "2.0", binaries=("win64",))
    argv = ["run", str(work / "step.toml"), "--plant", str(fmu), "--map", str(work / "foreign_map.toml"),
            "--out", str(work / "win" / "run")]
    _one_line_exit_2(argv, capsys, "no binary for this platform (linux64); it has binaries for: win64")
    _one_line_exit_2(["validate", str(fmu), "--map", str(work / "foreign_map.toml")], capsys, "win64")
    _one_line_exit_2(["linearize", "--plant", str(fmu), "--map", str(work / "foreign_map.toml"),
                      "--out", str(work / "win" / "m.json")], capsys, "win64")


def test_source_fmu_compiles_once_or_is_refused_without_a_compiler(work, capsys, monkeypatch, tmp_path):
    fmu = fe.build(work / "src", "3.0", binaries=("x86_64-windows",), sources=True)
    monkeypatch.setenv("RCCI_COSIM_CACHE", str(tmp_path / "cache"))
    argv = ["run", str(work / "step.toml"), "--plant", str(fmu), "--map", str(work / "foreign_map.toml"),
            "--out", str(work / "src" / "run"), "--cycles", "5"]
    monkeypatch.setenv("CC", "no-such-compiler")
    _one_line_exit_2(argv, capsys, "no binary for this platform (x86_64-linux)", "x86_64-windows",
                     "ships sources/, but no C compiler")
    monkeypatch.delenv("CC")
    assert main(argv) == 0
    binary = json.loads((work / "src" / "run" / "PSSC.json").read_text())["fmus"]["plant"]["binary"]
    assert binary["compiled_from_sources"] is True and binary["cache"].startswith(str(tmp_path / "cache"))
    assert len(list((tmp_path / "cache" / "compiled").iterdir())) == 1  # once, by SHA-256
    monkeypatch.setenv("CC", "no-such-compiler")  # the cache needs no compiler any more
    assert main(argv) == 0


def test_source_fmu_that_does_not_compile_is_refused_naming_the_compilers_error(work, capsys, monkeypatch, tmp_path):
    """A C file of sources/ with an error: one line naming the file and the compiler's first message; nothing is
    left in the cache, so a fixed FMU compiles."""
    fmu = fe.build(work / "bad", "3.0", binaries=("x86_64-windows",), sources=True)
    broken = tmp_path / "broken.fmu"
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(broken, "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            if item.filename.startswith("sources/") and item.filename.endswith(".c"):
                data += b"\nthis is not C;\n"
            dst.writestr(item, data)
    monkeypatch.setenv("RCCI_COSIM_CACHE", str(tmp_path / "cache"))
    argv = ["run", str(work / "step.toml"), "--plant", str(broken), "--map", str(work / "foreign_map.toml"),
            "--out", str(work / "bad" / "run"), "--cycles", "5"]
    _one_line_exit_2(argv, capsys, "no binary for this platform (x86_64-linux); compiling its sources/ failed:",
                     ".c failed (", "error")
    assert list((tmp_path / "cache" / "compiled").iterdir()) == []


@pytest.mark.parametrize("version", ["2.0", "3.0"])
def test_scenario_controller_keys_a_third_party_controller_lacks(built, tmp_path, capfd, version):
    """fig2's [controller] FQ_min with a C controller (FMI 2.0 and 3.0) without that parameter: one warning,
    recorded; --strict: 2."""
    variables = [Var("CA50", "input", start=5.6, unit="CAD"), Var("IMEP", "input", start=599.0, unit="kPa"),
                 Var("CA50_ref", "input", start=5.6, unit="CAD"), Var("IMEP_ref", "input", start=599.0, unit="kPa"),
                 Var("SOI", "output", start=40.0, unit="CAD"), Var("FQ", "output", start=18.0, unit="mg")]
    step = ("v[4] += 0.5 * (v[2] - v[0]); v[5] += 0.01 * (v[3] - v[1]);"
            "v[4] = fmin(60, fmax(20, v[4])); v[5] = fmin(24, fmax(15, v[5])); return 0;")
    ctrl = build_fmu(tmp_path, "IntegralCtrl", variables, step=step, fmi_version=version)
    argv = ["run", "fig2", "--plant", str(built("RCCIEngine")), "--controller", str(ctrl), "--cycles", "5",
            "--out", str(tmp_path / "run")]
    assert main(argv) == 0
    err = capfd.readouterr().err
    assert "warning: scenario fig2: [controller] FQ_min not applied: controller FMU IntegralCtrl.fmu" in err
    meta = json.loads((tmp_path / "run" / "IntegralCtrl.json").read_text())
    assert meta["scenario_keys_not_applied"] == {"controller": ["FQ_min"]} and meta["completed"]
    assert meta["fmus"]["controller"]["fmiVersion"] == version
    _one_line_exit_2(argv + ["--strict"], capfd, "IntegralCtrl.fmu: has no variable 'FQ_min'")


def test_fmi3_twin_linearizes_and_regresses_like_the_fmi2_engine(designed, engines, work, capsys):
    """linearize and regress take the FMI 3.0 engine as well: the same model; a baseline recorded with the
    FMI 2.0 engine passes with the FMI 3.0 one."""
    m3 = work / "foreign3.json"
    assert main(["linearize", "--plant", str(engines["3.0"]), "--map", str(work / "foreign_map.toml"),
                 "--out", str(m3)]) == 0
    a, b = json.loads(designed[0].read_text()), json.loads(m3.read_text())
    assert b["plant"]["fmi_version"] == "3.0"
    for key in ("A", "B", "C", "x0", "u0"):
        assert a[key] == b[key], key
    base = work / "base"
    assert main(["regress", "--record", str(base), "--plant", str(engines["2.0"]), "--controller", str(designed[1]),
                 "--map", str(work / "foreign_map.toml"), "--scenarios", str(work / "step.toml")]) == 0
    assert main(["regress", "--baseline", str(base), "--plant", str(engines["3.0"]), "--controller",
                 str(designed[1]), "--map", str(work / "foreign_map.toml"), "--report", str(work / "report")]) == 0
    assert "PASS: 1 of 1 runs" in capsys.readouterr().out


@pytest.fixture(scope="module")
def unitless(work):
    """The engine with no unit on any variable (FMI 3.0, as pythonfmu3 writes it), its maps: plain renames
    and one that declares the units the FMU leaves blank."""
    fmu = fe.build(work / "unitless", "3.0", units=False)
    declared = work / "unitless" / "declared_map.toml"
    declared.write_text('[plant]\nSOI = { name = "soi_deg", unit = "deg" }\nFQ = { name = "fuel_mg", unit = "mg" }\n'
                        'CA50 = { name = "ca50_deg", unit = "deg" }\nIMEP = { name = "imep_bar", unit = "bar" }\n'
                        'N_e = { name = "speed", unit = "1/min" }\n')
    return fmu, work / "foreign_map.toml", declared


def test_validate_warns_for_each_unitless_mapped_variable(unitless, capsys):
    fmu, renames, declared = unitless
    assert main(["validate", str(fmu), "--map", str(renames)]) == 0
    out = capsys.readouterr().out
    assert "warning: plant contract: IMEP (mapped to 'imep_bar') declares no unit: taken as 'kPa'" in out, out
    assert "SOI (mapped to 'soi_deg') declares no unit: taken as 'CAD'" in out
    assert main(["validate", str(fmu), "--map", str(declared)]) == 0
    out = capsys.readouterr().out
    assert "IMEP (mapped to 'imep_bar') declares no unit" not in out
    assert "unit conversion: IMEP [kPa] = 100 * FMU [bar] (by unit meaning)" in out, out


def test_run_warns_records_and_strict_refuses_a_unitless_variable(unitless, work, built, capfd):
    fmu, renames, declared = unitless
    base = ["run", str(work / "step.toml"), "--plant", str(fmu), "--controller", str(built("PSSC")),
            "--cycles", "3"]
    assert main(base + ["--map", str(renames), "--out", str(work / "unitless" / "run")]) == 0
    err = capfd.readouterr().err
    assert err.count("IMEP (mapped to 'imep_bar') declares no unit: taken as 'kPa'") == 1, err
    meta = json.loads((work / "unitless" / "run" / "PSSC.json").read_text())
    assert meta["fmus"]["plant"]["unit_conversions"]["IMEP"] == {"fmu_unit": None, "contract_unit": "kPa", "scale": 1.0,
                                                        "offset": 0.0, "by": "assumed"}
    assert main(base + ["--map", str(renames), "--strict", "--out", str(work / "unitless" / "strict")]) == 2
    assert "declares no unit" in capfd.readouterr().err
    assert main(base + ["--map", str(declared), "--strict", "--out", str(work / "unitless" / "declared")]) == 0
    meta = json.loads((work / "unitless" / "declared" / "PSSC.json").read_text())
    assert meta["fmus"]["plant"]["unit_conversions"]["IMEP"]["scale"] == 100.0
    assert meta["fmus"]["plant"]["map"]["IMEP"]["unit"] == "bar"


def test_a_unit_declared_in_the_map_feeds_the_pssc_in_kpa(unitless, work, built):
    """The map's unit converts the run's values: 8 bar in the FMU is 800 kPa at the controller."""
    from cosim.loop.plan import make_plan
    from cosim.loop.scenario import load_map, load_scenario

    fmu, _, declared = unitless
    p = make_plan(fmu, built("PSSC"), load_scenario(work / "step.toml"), cmap=load_map(declared))
    assert p.plant.contract_value("IMEP", 8.0) == 800.0 and p.warnings == []
    assert p.h == pytest.approx(120.0 / 1500.0)



def test_linearize_warns_for_a_unitless_variable_and_strict_refuses_it(unitless, work, capsys):
    fmu, renames, _ = unitless
    argv = ["linearize", "--plant", str(fmu), "--map", str(renames), "--cycles", "100"]
    assert main(argv + ["--strict", "--out", str(work / "unitless" / "strict.json")]) == 2
    assert "declares no unit" in capsys.readouterr().err and not (work / "unitless" / "strict.json").exists()
    assert main(argv + ["--out", str(work / "unitless" / "assumed.json")]) == 0
    assert "warning: plant FMU ForeignEngine.fmu: IMEP (mapped to 'imep_bar') declares no unit" in \
        capsys.readouterr().err
    model = json.loads((work / "unitless" / "assumed.json").read_text())
    assert model["plant"]["unit_conversions"]["IMEP"]["by"] == "assumed"
    assert any("IMEP (mapped to 'imep_bar') declares no unit" in w for w in model["plant"]["unit_warnings"])


def test_demo_and_export_ssp_take_the_map(designed, engines, work, built, capsys):
    from fmpy.util import read_csv as read

    renames = str(work / "foreign_map.toml")
    assert main(["demo", "--plant", str(engines["2.0"]), "--map", renames, "--out", str(work / "demo")]) == 0
    rows = read(str(work / "demo" / "openloop.csv"))
    assert rows.dtype.names[1:] == ("SOI", "FQ", "CA50", "IMEP")
    assert rows["IMEP"][0] == pytest.approx(800.0, abs=1e-6) and rows["SOI"][0] == 25.0   # kPa, by unit meaning
    assert main(["demo", "--plant", str(built("PSSC")), "--out", str(work / "demo_ctrl")]) == 2
    assert "does not fulfil the plant interface contract" in capsys.readouterr().err
    out = work / "loop.ssp"
    assert main(["export-ssp", str(work / "step.toml"), "--plant", str(engines["2.0"]), "--controller",
                 str(designed[1]), "--map", renames, "--out", str(out)]) == 0
    assert "LinearTransformation (factor 100, offset 0), which fmpy.ssp 0.3.32 does not apply" in capsys.readouterr().out
    ssd = zipfile.ZipFile(out).read("SystemStructure.ssd").decode()
    assert 'startConnector="imep_bar"' in ssd and 'endConnector="soi_deg"' in ssd
    assert '<ssc:LinearTransformation factor="100.0" offset="0.0"' in ssd
    assert 'name="speed"' in ssd                                # the operating N_e under the FMU's name


def test_a_binary_named_otherwise_than_the_model_identifier_is_named(engines, work, capsys):
    fmu = work / "misnamed.fmu"
    with zipfile.ZipFile(engines["2.0"]) as src, zipfile.ZipFile(fmu, "w") as dst:
        for info in src.infolist():
            dst.writestr(info.filename.replace("linux64/ForeignEngine.so", "linux64/foreign_engine.so"), src.read(info))
    assert main(["validate", str(fmu)]) == 2
    [err] = capsys.readouterr().err.strip().splitlines()
    assert "no binary for this platform (linux64); it has binaries for: linux64; looked for " \
           "binaries/linux64/ForeignEngine.so (its model identifier 'ForeignEngine'), but binaries/linux64/ holds " \
           "binaries/linux64/foreign_engine.so: the file name must be the model identifier" in err, err
