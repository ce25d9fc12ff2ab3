"""Interface check of candidate FMUs against the contracts (cosim/contract.py), before any run.

The candidates are copies of our engine FMU with a patched modelDescription.xml
(the check reads the XML only; none of them is ever instantiated).
"""
from __future__ import annotations

import re
import zipfile
from pathlib import Path

import pytest

from cosim import contract
from cosim.cli import main
from cosim.scenario import Link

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
    """Wrong unit (IMEP in bar), missing variable (CA50 renamed), wrong causality (SOI a parameter)."""
    return _patched(built("RCCIEngine"), tmp_path_factory.mktemp("bad") / "BadEngine.fmu", [
        (r'(name="IMEP".*?unit=)"kPa"', r'\1"bar"'),
        (r'name="CA50"', 'name="ca50_deg"'),
        (r'(name="SOI"[^>]*causality=)"input"', r'\1"parameter" variability="fixed"'),
    ])


def test_our_fmus_fulfil_their_contracts(built):
    assert contract.interface_problems(built("RCCIEngine"), "plant", h=0.12) == []
    assert contract.interface_problems(built("PSSC"), "controller", h=0.12) == []


def test_mismatch_list(bad_plant):
    problems = contract.interface_problems(bad_plant, "plant", h=0.12)
    text = "\n".join(problems)
    assert "IMEP: unit 'bar', expected 'kPa'" in text
    assert "missing output CA50 (Real, CAD)" in text
    assert "SOI: causality 'parameter', expected 'input'" in text
    assert text.splitlines()[-1].startswith("its variables: ") and "ca50_deg" in text
    # through a map the renamed output is found, a scaled IMEP is not unit-checked
    mapped = contract.interface_problems(bad_plant, "plant", {"CA50": Link("ca50_deg"),
                                                              "IMEP": Link("IMEP", 100.0)}, h=0.12)
    assert mapped == ["SOI: causality 'parameter', expected 'input'"]


@pytest.mark.parametrize("command", ["run", "regress"])
def test_run_and_regress_refuse_with_exit_2(command, bad_plant, built, tmp_path, capsys):
    argv = (["run", "fig2", "--controller", str(built("PSSC")), "--out", str(tmp_path)] if command == "run" else
            ["regress", "--baseline", str(REFERENCE), "--report", str(tmp_path)])
    assert main(argv + ["--plant", str(bad_plant)]) == 2
    err = capsys.readouterr().err
    assert "does not fulfil the plant interface contract (4 mismatch(es))" in err
    assert "- IMEP: unit 'bar', expected 'kPa'" in err and "- missing output CA50" in err
    assert not list(tmp_path.glob("*.csv")) and not (tmp_path / "runs").exists()  # refused before any run


def test_step_size_capability(built, tmp_path):
    fixed = _patched(built("RCCIEngine"), tmp_path / "Fixed.fmu", [
        (r'canHandleVariableCommunicationStepSize="true"', 'canHandleVariableCommunicationStepSize="false"')])
    assert contract.interface_problems(fixed, "plant", h=0.12) == []  # its default step is one cycle
    assert "fixed step is 0.12 s; the master steps one engine cycle (0.06 s)" in \
        contract.interface_problems(fixed, "plant", h=0.06)[0]
    me = _patched(built("RCCIEngine"), tmp_path / "ME.fmu", [(r'<CoSimulation needsExecutionTool="true"', '<ModelExchange')])
    assert any("no co-simulation interface" in p for p in contract.interface_problems(me, "plant", h=0.12))
