"""Interface check of candidate FMUs against the contracts (cosim/loop/contract.py), before any run.

The candidates are copies of our engine FMU with a patched modelDescription.xml
(the check reads the XML only; none of them is ever instantiated).
"""
from __future__ import annotations

import re
import zipfile
from pathlib import Path

import pytest

from cosim.loop import contract
from cosim.cli.main import main
from cosim.loop.scenario import Link

REFERENCE = Path(__file__).resolve().parents[1] / "models" / "reference"


def _patched(src: Path, dst: Path, edits) -> Path:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml":
                text = data.decode()
                for pattern, repl in edits:
                    text, n = re.subn(pattern, repl, text, count=1, flags=re.S)
                    assert n == 1, pattern
                data = text.encode()
            zout.writestr(item, data)
    return dst


@pytest.fixture(scope="module")
def bad_plant(built, tmp_path_factory):
    """Wrong unit (IMEP in kg: not a pressure), missing variable (CA50 renamed), wrong causality (SOI a parameter)."""
    return _patched(built("RCCIEngine"), tmp_path_factory.mktemp("bad") / "BadEngine.fmu", [
        (r'(name="IMEP".*?unit=)"kPa"', r'\1"kg"'),
        (r'name="CA50"', 'name="ca50_deg"'),
        (r'(name="SOI"[^>]*causality=)"input"', r'\1"parameter" variability="fixed"'),
    ])


def test_our_fmus_fulfil_their_contracts(built):
    assert contract.interface_problems(built("RCCIEngine"), "plant", h=0.12) == []
    assert contract.interface_problems(built("PSSC"), "controller", h=0.12) == []


def test_mismatch_list(bad_plant):
    problems = contract.interface_problems(bad_plant, "plant", h=0.12)
    text = "\n".join(problems)
    assert "IMEP: unit 'kg' (kg) is not compatible with 'kPa' (kg m^-1 s^-2)" in text
    assert "missing output CA50 (Real, CAD)" in text
    assert "SOI: causality 'parameter', expected 'input'" in text
    assert text.splitlines()[-1].startswith("its variables: ") and "ca50_deg" in text
    # through a map the renamed output is found, a scaled IMEP is not unit-checked
    mapped = contract.interface_problems(bad_plant, "plant", {"CA50": Link("ca50_deg"),
                                                              "IMEP": Link("IMEP", 100.0)}, h=0.12)
    assert mapped == ["SOI: causality 'parameter', expected 'input'"]


@pytest.mark.parametrize("command", ["run", "regress"])
def test_run_and_regress_refuse_with_exit_2(command, bad_plant, built, native_fmu_dir, tmp_path, capsys):
    argv = (["run", "fig2", "--controller", str(built("PSSC")), "--out", str(tmp_path)] if command == "run" else
            ["regress", "--baseline", str(REFERENCE), "--fmus", str(native_fmu_dir), "--report", str(tmp_path)])
    assert main(argv + ["--plant", str(bad_plant)]) == 2
    err = capsys.readouterr().err
    assert "does not fulfil the plant interface contract (4 mismatch(es))" in err
    assert "- IMEP: unit 'kg' (kg) is not compatible with 'kPa'" in err and "- missing output CA50" in err
    assert not list(tmp_path.glob("*.csv")) and not (tmp_path / "runs").exists()  # refused before any run


def test_step_size_capability(built, tmp_path):
    fixed = _patched(built("RCCIEngine"), tmp_path / "Fixed.fmu", [
        (r'canHandleVariableCommunicationStepSize="true"', 'canHandleVariableCommunicationStepSize="false"')])
    assert contract.interface_problems(fixed, "plant", h=0.12) == []  # its default step is one cycle
    assert "fixed step is 0.12 s; the master steps one engine cycle (0.06 s)" in \
        contract.interface_problems(fixed, "plant", h=0.06)[0]
    me = _patched(built("RCCIEngine"), tmp_path / "ME.fmu", [(r'<CoSimulation needsExecutionTool="true"', '<ModelExchange')])
    assert any("no co-simulation interface" in p for p in contract.interface_problems(me, "plant", h=0.12))


# -- `rcci-cosim validate`: the same check as run/regress, through a map -------------------
def test_validate_accepts_what_run_accepts(built, tmp_path, capsys):
    """A unit-less output and a missing optional output are no problem for run, so none for validate."""
    lax = _patched(built("RCCIEngine"), tmp_path / "Lax.fmu", [
        (r'(name="T_soc".*?) unit="K"', r'\1'),
        (r'name="SOC"', 'name="soc_deg"'),
    ])
    assert contract.interface_problems(lax, "plant", h=0.12) == []
    assert main(["validate", str(lax)]) == 0
    out = capsys.readouterr().out
    assert "0 problem(s) (fmpy validation + plant interface contract)" in out, out


def test_validate_with_a_map(built, tmp_path, capsys):
    renamed = _patched(built("RCCIEngine"), tmp_path / "Renamed.fmu", [(r'name="CA50"', 'name="ca50_deg"')])
    assert main(["validate", str(renamed), "--contract", "plant"]) == 1
    out = capsys.readouterr().out
    assert "plant contract: missing output CA50 (Real, CAD)" in out
    cmap = tmp_path / "map.toml"
    cmap.write_text('[plant]\nCA50 = "ca50_deg"\n')
    assert main(["validate", str(renamed), "--map", str(cmap)]) == 0
    out = capsys.readouterr().out
    assert f"0 problem(s) (fmpy validation + plant interface contract, through {cmap})" in out, out
    # the map's own mistakes are mismatches too
    cmap.write_text('[plant]\nCA50 = "no_such"\n')
    assert main(["validate", str(renamed), "--map", str(cmap)]) == 1
    assert "missing output CA50 (mapped to 'no_such')" in capsys.readouterr().out
    assert main(["validate", str(renamed), "--map", str(tmp_path / "none.toml")]) == 2
    err = capsys.readouterr().err
    assert "no such file" in err and "Traceback" not in err


def test_old_strict_check_is_gone():
    assert not hasattr(contract, "check")  # one check: interface_problems


# -- the engine cycle of the interface check is the master's ----------------------------
def _scenario(tmp_path, operating: str = "", plant: str = "") -> "object":
    from cosim.loop.scenario import load_scenario

    path = tmp_path / "sc.toml"
    path.write_text(f"cycles = 3\n[targets]\nCA50 = [[1, 6.0]]\nIMEP = [[1, 600.0]]\n[operating]\n{operating}\n"
                    f"[plant]\n{plant}\n")
    return load_scenario(path)


def test_cycle_seconds_follows_the_master(built, tmp_path):
    from cosim.loop.plan import cycle_seconds

    fast = _patched(built("RCCIEngine"), tmp_path / "Fast.fmu", [(r'(name="N_e".*?start=)"1000"', r'\1"1500"')])
    assert cycle_seconds(fast, _scenario(tmp_path)) == pytest.approx(0.08)  # the FMU's start value
    assert cycle_seconds(fast, _scenario(tmp_path, "N_e = 1200.0")) == pytest.approx(0.1)
    assert cycle_seconds(fast, _scenario(tmp_path, "N_e = 1200.0", "N_e = 600.0")) == pytest.approx(0.2)
    assert cycle_seconds(fast, _scenario(tmp_path, "N_e = 1200.0"), {"plant": {"N_e": "2000"}}) == pytest.approx(0.06)
    # a plant speed in krpm through the map: start 1.5 krpm = 1500 rpm; --set by contract or by FMU name
    krpm = _patched(built("RCCIEngine"), tmp_path / "Krpm.fmu", [
        (r'name="N_e"(.*?)start="1000" unit="rpm"', r'name="n_krpm"\1start="1.5"')])
    links = {"N_e": Link("n_krpm", 1000.0)}
    assert cycle_seconds(krpm, _scenario(tmp_path), links=links) == pytest.approx(0.08)
    assert cycle_seconds(krpm, _scenario(tmp_path), {"plant": {"N_e": "2000"}}, links) == pytest.approx(0.06)
    assert cycle_seconds(krpm, _scenario(tmp_path), {"plant": {"n_krpm": "0.6"}}, links) == pytest.approx(0.2)
    # no N_e in the plant (not mapped): the scenario's, else 1000 rpm
    assert cycle_seconds(krpm, _scenario(tmp_path)) == pytest.approx(0.12)
    assert cycle_seconds(krpm, _scenario(tmp_path, "N_e = 1500.0")) == pytest.approx(0.08)
    with pytest.raises(ValueError, match="N_e"):
        cycle_seconds(fast, _scenario(tmp_path), {"plant": {"N_e": "0"}})


def test_fixed_step_plant_at_its_own_speed_passes_the_check(built, tmp_path, capsys):
    """A fixed-step plant whose start N_e is 1500 rpm steps 0.08 s, as the master would (no N_e in the scenario)."""
    fixed = _patched(built("RCCIEngine"), tmp_path / "Fixed1500.fmu", [
        (r'canHandleVariableCommunicationStepSize="true"', 'canHandleVariableCommunicationStepSize="false"'),
        (r'stepSize="0.12"', 'stepSize="0.08"'),
        (r'(name="N_e".*?start=)"1000"', r'\1"1500"'),
    ])
    sc = tmp_path / "sc.toml"
    sc.write_text("cycles = 3\n[targets]\nCA50 = [[1, 6.0]]\nIMEP = [[1, 600.0]]\n")
    code = main(["export-ssp", str(sc), "--plant", str(fixed), "--controller", str(built("PSSC")),
                 "--out", str(tmp_path / "loop.ssp")])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "h = 0.08 s" in captured.out


# -- regress --record: every controller is checked, labels are unique ----------------------
def test_record_checks_every_controller(built, tmp_path, capsys):
    bad = _patched(built("DSMC"), tmp_path / "BadDSMC.fmu", [(r'(name="FQ".*?unit=)"mg"', r'\1"s"')])
    rec = tmp_path / "rec"
    code = main(["regress", "--record", str(rec), "--plant", str(built("RCCIEngine")),
                 "--controller", str(built("PSSC")), str(bad), "--scenarios", "fig2", "--cycles", "2"])
    err = capsys.readouterr().err
    assert code == 2, err
    assert f"controller FMU {bad} does not fulfil the controller interface contract" in err
    assert "- FQ: unit 's' (s) is not compatible with 'mg' (kg)" in err and "Traceback" not in err
    assert not (rec / "fig2").exists()  # refused before any run


def test_record_refuses_two_controllers_with_one_label(built, tmp_path, capsys):
    import shutil

    copy = tmp_path / "PSSC_retuned.fmu"
    shutil.copyfile(built("PSSC"), copy)
    rec = tmp_path / "rec"
    code = main(["regress", "--record", str(rec), "--plant", str(built("RCCIEngine")),
                 "--controller", str(built("PSSC")), str(copy), "--scenarios", "fig2", "--cycles", "2"])
    err = capsys.readouterr().err
    assert code == 2, err
    assert f"{built('PSSC')}, {copy} share the label 'PSSC'" in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not (rec / "fig2").exists()
