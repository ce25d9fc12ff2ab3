"""Master tests with small pythonfmu FMUs built here (tests/fmus/, nothing of ours bundled).

The FMU that raises runs in a subprocess: a Python exception inside a
pythonfmu FMU may corrupt the host's heap (see fmu_common/slave.py).
"""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from fmpy.util import read_csv

from cosim.loop import master
from cosim.loop import progress
from cosim.cli.main import main
from cosim.fmi.fmu_io import FMUError
from cosim.loop.scenario import Scenario, load_map, load_scenario

@pytest.fixture
def small_scenario(tmp_path):
    path = tmp_path / "small.toml"
    path.write_text("cycles = 8\n[targets]\nCA50 = [[1, 1.0]]\nIMEP = [[1, 600.0], [5, 500.0]]\n")
    return path


@pytest.mark.parametrize("order, expected", [("gauss-seidel", [0, 1, 2, 3, 4, 5, 6, 7]),
                                             ("jacobi", [0, 1, 1, 2, 2, 3, 3, 4])])
def test_step_order_loop_delay(test_fmus, small_scenario, tmp_path, order, expected):
    """Identity plant (CA50 = SOI) + controller SOI = CA50 + 1: SOI grows by one per loop delay."""
    sc = load_scenario(small_scenario)
    r = master.run(test_fmus["identity"], test_fmus["counter"], sc, tmp_path, order=order)
    data = read_csv(str(r.csv))
    assert list(data["SOI"]) == expected            # u(k+1) = y(k) + 1 vs u(k+1) = y(k-1) + 1
    assert list(data["CA50"]) == expected            # identity plant: y(k) = u(k)
    assert list(data["FQ"]) == [0.0] + [600.0] * 3 + [500.0] * 4  # initial output, then the target of its cycle
    assert np.allclose(data["time"], 0.12 * np.arange(1, 9), rtol=0, atol=1e-15)
    meta = json.loads(r.meta.read_text())
    assert meta["order"] == order and meta["loop_delay_cycles"] == master.DELAY[order]
    assert meta["completed"] and meta["cycles_done"] == 8
    assert set(meta["fmus"]["plant"]) >= {"path", "sha256", "guid", "generationTool"}


def test_connection_map_scale(test_fmus, built, tmp_path):
    """Third-party names (soi, fuel, ca50, imep_bar [bar]) through a map, in closed loop with our PSSC."""
    cmap = tmp_path / "map.toml"
    cmap.write_text('[plant]\nSOI = "soi"\nFQ = "fuel"\nCA50 = "ca50"\nIMEP = { name = "imep_bar", scale = 100.0 }\n')
    sc = Scenario("mapped", 40, {"CA50": [(1, 7.0)], "IMEP": [(1, 560.0), (21, 650.0)]})
    r = master.run(test_fmus["bar"], built("PSSC"), sc, tmp_path / "out", cmap=load_map(cmap))
    data = read_csv(str(r.csv))
    assert abs(data["IMEP"][19] - 560.0) < 2.0 and abs(data["IMEP"][-1] - 650.0) < 2.0  # kPa, not bar
    assert abs(data["CA50"][-1] - 7.0) < 0.2
    assert json.loads(r.meta.read_text())["fmus"]["plant"]["map"]["IMEP"] == {"name": "imep_bar", "scale": 100.0,
                                                                              "offset": 0.0}


def test_map_names_missing_variable(test_fmus, small_scenario, tmp_path, capsys):
    cmap = tmp_path / "map.toml"
    cmap.write_text('[plant]\nIMEP = "imep_kpa"\n')
    with pytest.raises(FMUError, match="imep_kpa.*its variables: CA50, FQ, IMEP, SOI, fail_at, fail_mode"):
        master.run(test_fmus["identity"], test_fmus["counter"], load_scenario(small_scenario), tmp_path,
                   cmap=load_map(cmap))
    assert not (tmp_path / "CosimTestCounterController.csv").exists()  # stopped before the run
    code = main(["run", str(small_scenario), "--plant", str(test_fmus["identity"]), "--controller",
                 str(test_fmus["counter"]), "--map", str(cmap), "--out", str(tmp_path)])
    assert code == 2 and "its variables" in capsys.readouterr().err


def test_unknown_parameter_lists_variables(test_fmus, small_scenario, tmp_path):
    with pytest.raises(FMUError, match="no variable 'cv_CA50'.*its variables"):
        master.run(test_fmus["identity"], test_fmus["counter"], load_scenario(small_scenario), tmp_path,
                   overrides={"plant": {"cv_CA50": "2"}, "controller": {}})


@pytest.mark.parametrize("fail_at", [1, 5])
def test_discard_stops_run_keeps_rows(test_fmus, small_scenario, tmp_path, fail_at):
    """An FMU returning fmi2Discard (pythonfmu cannot return fmi2Error): message names FMU, call, cycle, log."""
    with pytest.raises(master.CosimError) as info:
        master.run(test_fmus["identity"], test_fmus["counter"], load_scenario(small_scenario), tmp_path,
                   overrides={"plant": {"fail_mode": 1, "fail_at": fail_at}})
    msg = str(info.value)
    assert "plant FMU CosimTestIdentityPlant.fmu" in msg and "fmi2DoStep returned DISCARD" in msg
    assert f"cycle {fail_at}" in msg and f"deliberate discard at cycle {fail_at}" in msg
    lines = info.value.result.csv.read_text().splitlines()
    assert lines[0].startswith('"time","cycle"') and len(lines) == fail_at  # header + rows before the failure
    if fail_at > 1:
        assert list(read_csv(str(info.value.result.csv))["cycle"]) == list(range(1, fail_at))
    meta = json.loads(info.value.result.meta.read_text())
    assert meta["completed"] is False and meta["cycles_done"] == fail_at - 1 and "DISCARD" in meta["error"]


def test_raising_fmu_in_subprocess(test_fmus, small_scenario, tmp_path):
    """A pythonfmu FMU whose Python raises returns fmi2Fatal: exit 1, message, rows kept, no crash."""
    done = subprocess.run([sys.executable, "-m", "cosim", "run", str(small_scenario), "--plant",
                           str(test_fmus["identity"]), "--controller", str(test_fmus["counter"]),
                           "--set", "plant.fail_mode=2", "--set", "plant.fail_at=5", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 1, done.stderr
    assert "cycle 5" in done.stderr and "FATAL" in done.stderr and "deliberate exception at cycle 5" in done.stderr
    assert "Traceback" not in done.stderr.split("FMU log:")[0]
    data = read_csv(str(tmp_path / "CosimTestCounterController.csv"))
    assert list(data["cycle"]) == [1, 2, 3, 4]


@pytest.mark.parametrize("argv, text", [
    (["run", "--plant", "/no/such.fmu"], "no such file"),
    (["run", "--plant", __file__], "not an FMU"),
    (["run", "nosuch_scenario"], "no scenario 'nosuch_scenario'"),
])
def test_unusable_input_one_line(argv, text, capsys, built, tmp_path):
    argv = argv + ["--controller", str(built("PSSC")), "--out", str(tmp_path)]
    if "--plant" not in argv:
        argv += ["--plant", str(built("RCCIEngine"))]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert text in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_same_seed_byte_identical_csv(built, tmp_path):
    """Cyclic variability and noise on: the same scenario and seed give byte-identical CSVs."""
    sc = load_scenario("fig5b")
    a = master.run(built("RCCIEngine"), built("PSSC"), sc, tmp_path / "a", cycles=30)
    b = master.run(built("RCCIEngine"), built("PSSC"), sc, tmp_path / "b", cycles=30)
    assert a.csv.read_bytes() == b.csv.read_bytes()
    data = read_csv(str(a.csv))
    assert len(data) == 30 and {"CA50", "IMEP", "SOI", "FQ", "CA50_adm", "status", "misfire"} <= set(data.dtype.names)
    assert np.std(data["IMEP"][5:]) > 5.0  # the variability is really on
    c = master.run(built("RCCIEngine"), built("PSSC"), sc, tmp_path / "c", cycles=30,
                   overrides={"plant": {"seed": "7"}, "controller": {}})
    assert c.csv.read_bytes() != a.csv.read_bytes()
    assert read_csv(str(a.timing))["solve_time"].size == 30


def test_run_metrics_computed_while_streaming_equal_those_of_its_files(built, tmp_path):
    """The master's metrics (rows fed as they are written) are the metrics of the CSV and timing CSV
    it wrote."""
    from cosim.loop import metrics

    r = master.run(built("RCCIEngine"), built("PSSC"), load_scenario("fig2"), tmp_path, cycles=150)
    assert r.metrics is not None and r.metrics["cycles"] == 150 and "solve_time" in r.metrics
    assert r.metrics == metrics.compute(r.csv)
    assert r.metrics["controller"] == "PSSC" and r.metrics["scenario"] == "fig2"


def test_run_cli_default_writes_csv_and_plot(built, tmp_path, capsys):
    code = main(["run", "fig2", "--plant", str(built("RCCIEngine")), "--controller", str(built("PSSC")),
                 "--cycles", "20", "--out", str(tmp_path), "--plot", "--set", "controller.N=4"])
    assert code == 0
    out = capsys.readouterr().out
    assert "results:" in out and "plot:" in out and (tmp_path / "PSSC.png").is_file()
    meta = json.loads((tmp_path / "PSSC.json").read_text())
    assert meta["parameters"]["controller"]["N"] == 4 and meta["seed"] == 2018
    assert meta["parameters"]["plant"]["N_e"] == 1000.0 and meta["h"] == 0.12


def test_progress_bar_quiet_when_not_a_terminal(capsys):
    bar = progress.Progress(100, "x", after=0.0)
    bar.update(50)
    bar.close()
    assert capsys.readouterr().out == ""


def _fmu_with(path, xml: str):
    """A zip with only ``xml`` as modelDescription.xml (never instantiated)."""
    import zipfile

    with zipfile.ZipFile(path, "w") as z:
        z.writestr("modelDescription.xml", xml)
    return path


def test_model_exchange_only_is_refused_clearly_fmi3_is_checked(built, tmp_path, capsys):
    import zipfile

    with zipfile.ZipFile(built("RCCIEngine")) as z:
        xml = z.read("modelDescription.xml").decode()
    start = xml.index("<CoSimulation")
    end = xml.index("/>", start) + 2
    me_only = _fmu_with(tmp_path / "me_only.fmu", xml[:start] + '<ModelExchange modelIdentifier="RCCIEngine"/>' + xml[end:])
    fmi3 = _fmu_with(tmp_path / "fmi3.fmu", (
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        '<fmiModelDescription fmiVersion="3.0" modelName="X" instantiationToken="{0}">'
        '<CoSimulation modelIdentifier="X"/><ModelVariables>'
        '<Float64 name="time" valueReference="0" causality="independent" variability="continuous"/>'
        '</ModelVariables><ModelStructure/></fmiModelDescription>'))
    # the interface check names the one mismatch that matters: a header line and that mismatch
    assert main(["run", "--plant", str(me_only), "--controller", str(built("PSSC")), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "no co-simulation interface (model exchange only)" in err and len(err.strip().splitlines()) <= 2 \
        and "Traceback" not in err, err
    # FMI 3.0 is accepted: this one is refused for what it lacks, not for its version
    assert main(["run", "--plant", str(fmi3), "--controller", str(built("PSSC")), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "- missing input SOI (Real, CAD)" in err and "FMI version" not in err and "Traceback" not in err, err


def test_timing_csv_has_every_controller_solve(built, tmp_path):
    from fmpy.util import read_csv

    assert main(["run", "fig2", "--cycles", "12", "--plant", str(built("RCCIEngine")),
                 "--controller", str(built("PSSC")), "--out", str(tmp_path)]) == 0
    timing = read_csv(str(tmp_path / "PSSC_timing.csv"))
    assert list(timing["cycle"]) == list(range(1, 13))
    assert (timing["solve_time"] > 0.0).all()  # the step at the end of each cycle, no initial 0


@pytest.mark.parametrize("setting, name", [("controller.N=0", "N"), ("controller.objective=foo", "objective"),
                                           ("plant.seed=-1", "seed")])
def test_parameter_an_fmu_rejects_at_initialization_is_unusable_input(built, tmp_path, capsys, setting, name):
    code = main(["run", "fig2", "--plant", str(built("RCCIEngine")), "--controller", str(built("PSSC")),
                 "--set", setting, "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 2, err
    assert "initialization failed" in err and name in err and "Traceback" not in err


@pytest.mark.parametrize("kind, content, text", [
    ("map", 'plant = "x"\n', "must be a table [plant]"),
    ("scenario", 'name = "bad"\ncycles = 5\n[targets]\nCA50 = [[1, 6.0]]\nIMEP = [[1, 600.0]]\n[plant]\nN_e = [1]\n',
     "value [1] for Real variable 'N_e'"),
])
def test_malformed_input_files_are_unusable_input(built, tmp_path, capsys, kind, content, text):
    path = tmp_path / f"bad_{kind}.toml"
    path.write_text(content)
    argv = ["run", "--plant", str(built("RCCIEngine")), "--controller", str(built("PSSC")), "--out", str(tmp_path)]
    argv += ["--map", str(path)] if kind == "map" else [str(path)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert text in err and "Traceback" not in err, err


def test_an_unknown_operating_key_and_a_map_key_outside_the_contract_are_warned(plant_fmu, built, tmp_path):
    from cosim.loop.plan import make_plan
    from cosim.loop.scenario import Link

    sc = Scenario("typo", 2, {"CA50": [(1, 6.0)], "IMEP": [(1, 600.0)]}, operating={"T_inn": 340.0, "PR": 20.0})
    p = make_plan(plant_fmu, built("PSSC"), sc, cmap={"plant": {"IMEPx": Link("IMEP")}})
    [operating] = [w for w in p.warnings if "[operating]" in w]
    assert "[operating] T_inn is not an operating parameter of the plant contract (PR, T_in," in operating
    [key] = [w for w in p.warnings if "map key" in w]
    assert "plant FMU RCCIEngine.fmu: map key 'IMEPx' is not a plant contract name" in key
    r = master.execute(p, tmp_path)
    assert json.loads(r.meta.read_text())["warnings"] == p.warnings
