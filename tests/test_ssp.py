"""rcci-cosim export-ssp: SSP 1.0 file of the closed loop; validates; runs in fmpy.ssp like our jacobi master.

See cosim/tools/ssp.py for what fmpy.ssp (0.3.32) does differently (zero initial
connectors, accumulated time, row at the step's start) and how we align.
"""
from __future__ import annotations

import dataclasses
import zipfile

import numpy as np
import pytest
from fmpy.util import read_csv

from cosim.loop import master

from cosim.tools import ssp
from cosim.cli.main import main
from cosim.loop.scenario import load_scenario

CYCLES = 60


@pytest.fixture(scope="module")
def loop(built, tmp_path_factory):
    """fig4a with constant targets (CA50 7 CAD, IMEP 600 kPa: a CA50 step from the start point 5.6 CAD)."""
    sc = dataclasses.replace(load_scenario("fig4a"), targets={"CA50": [(1, 7.0)], "IMEP": [(1, 600.0)]},
                             cycles=CYCLES)
    out = tmp_path_factory.mktemp("ssp")
    exp = ssp.export(built("RCCIEngine"), built("PSSC"), sc, out / "loop.ssp")
    ref = master.run(built("RCCIEngine"), built("PSSC"), sc, out / "jacobi", order="jacobi")
    return exp, read_csv(str(ref.csv))


def test_ssp_layout_and_schema(loop):
    exp, _ = loop
    assert ssp.validate(exp.path) == []
    with zipfile.ZipFile(exp.path) as zf:
        assert sorted(zf.namelist()) == ["SystemStructure.ssd", "resources/PSSC.fmu", "resources/RCCIEngine.fmu"]
    from fmpy.ssp.ssd import read_ssd

    ssd = read_ssd(str(exp.path))  # fmpy validates against its schema, raises otherwise
    assert [c.name for c in ssd.system.elements] == ["controller", "plant"]
    assert len(ssd.system.connections) == 4
    assert ssp.experiment(exp.path) == {"startTime": 0.0, "stopTime": CYCLES * 0.12, "stepSize": 0.12,
                                        "cycles": CYCLES}
    assert exp.parameters["controller"]["CA50_ref"] == "7.0" and exp.parameters["plant"]["seed"] == "2018"
    assert exp.parameters["controller"]["delay_cycles"] == "2"  # the SSP loop is Jacobi: 2 cycles of delay


def test_fmpy_ssp_equals_our_jacobi_master(loop):
    exp, ref = loop
    res = ssp.simulate(exp.path)
    assert len(res) == CYCLES
    for name, (ours_ssp, ours_master) in ssp.aligned(res, ref).items():
        assert np.max(np.abs(ours_ssp - ours_master)) <= 1e-9, name
    # not trivially constant: the loop moves CA50 from 5.6 to 7 CAD
    assert abs(ref["CA50"][0] - 5.6) < 0.1 and abs(ref["CA50"][-1] - 7.0) < 0.05


def test_unmodified_simulate_ssp_runs_but_starts_from_zero_connectors(loop):
    """fmpy.ssp.simulate_ssp as is: n rows; its first step sees zero inputs (SOI = FQ = 0: a misfire
    cycle), so it is not our trajectory; the loop forgets the start only slowly."""
    exp, ref = loop
    raw = ssp.simulate_fmpy(exp.path)
    assert len(raw) == CYCLES and raw["time"][0] == 0.0
    assert raw["plant.misfire"][0] and not ref["misfire"][0]
    dev = {name: np.abs(a - b) for name, (a, b) in ssp.aligned(raw, ref).items()}
    assert dev["CA50"][0] > 1.0 and dev["CA50"][-1] < 1e-6


def test_export_cli(built, tmp_path, capsys):
    out = tmp_path / "fig2.ssp"
    assert main(["export-ssp", "fig2", "--plant", str(built("RCCIEngine")), "--controller", str(built("DSMC")),
                 "--out", str(out), "--target-cycle", "30"]) == 0
    text = capsys.readouterr().out
    assert "targets CA50 = 5 CAD, IMEP = 540 kPa" in text and "note: scenario fig2: target(s) CA50, IMEP vary" in text
    assert ssp.validate(out) == []
