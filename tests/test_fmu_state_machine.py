"""Our FMUs follow the FMI 2.0 calling sequence (fmu_common/slave.py), found by rcci-cosim fuzz.

Each test checks the answer to a fuzz finding or to an illegal call our FMUs
must refuse with a message; tests/fuzz_regressions/ holds saved sequences that
found them (a hang from a time jump, one from a state restored into
initialization mode, NaN outputs from huge cv_CA50 and noise_CA50), replayed
here against the FMUs as built.
"""
from __future__ import annotations

import re
import time
from pathlib import Path

import pytest

from cosim.tools import fuzz
from cosim.fmi.fmu_io import FMUError, FMUInstance

REGRESSIONS = Path(__file__).parent / "fuzz_regressions"
NAMES = ["RCCIEngine", "PSSC", "DSMC"]


def _errors(fmu, mark=0):
    return [text for label, text in fmu.log[mark:] if label == "ERROR"]


@pytest.mark.parametrize("name", NAMES)
def test_do_step_away_from_the_fmus_time_is_discarded_at_once(built, name):
    """Fuzz finding (hang): doStep(t = 120000 s) right after initialization ran a million cycles (minutes)."""
    with FMUInstance(built(name)) as f:
        f.initialize()
        f.do_step(0.0, 0.12)
        t0 = time.perf_counter()
        with pytest.raises(FMUError, match="DISCARD") as info:
            f.do_step(120000.0, 0.12)
        assert time.perf_counter() - t0 < 1.0
        assert "but the FMU is at t = 0.12 s" in str(info.value)
        f.do_step(0.12, 0.12)  # the right time still works
        f.do_step(0.12 + 0.12, 0.12)


def test_non_finite_plant_outputs_are_discarded(built):
    """Fuzz finding (non-finite output after OK): cv_CA50 = 1e15 CAD made IMEP, T_soc, P_soc NaN."""
    with FMUInstance(built("RCCIEngine")) as f:
        f.initialize(0.0, {"cv_CA50": 1e15})
        with pytest.raises(FMUError, match="DISCARD") as info:
            f.do_step(0.0, 0.12)
        assert "non-finite output" in str(info.value)
        with pytest.raises(FMUError, match="non-finite output"):  # and it stays failed
            f.do_step(0.0, 0.12)


@pytest.mark.parametrize("name", NAMES)
def test_do_step_outside_step_mode_is_discarded(built, name):
    with FMUInstance(built(name)) as f:
        with pytest.raises(FMUError, match="not allowed in state instantiated"):
            f.do_step(0.0, 0.12)
        f.initialize()
        f.do_step(0.0, 0.12)
        f.slave.terminate()
        with pytest.raises(FMUError, match="not allowed in state terminated"):
            f.do_step(0.12, 0.12)


def test_illegal_sets_and_mode_changes_are_logged_and_ignored(built):
    with FMUInstance(built("RCCIEngine")) as f:
        f.initialize()
        f.do_step(0.0, 0.12)
        f.do_step(0.12, 0.12)
        mark = len(f.log)
        f.set({"N_e": 2000.0, "CA50": 99.0})  # a fixed parameter and an output while stepping
        f.slave.exitInitializationMode()  # would reinitialize the model
        errors = _errors(f, mark)
        assert any("N_e, CA50 may not be set in state stepComplete" in e for e in errors), errors
        assert any("fmi2ExitInitializationMode is not allowed in state stepComplete" in e for e in errors), errors
        assert f.get(["N_e", "cycle"]) == {"N_e": 1000.0, "cycle": 2}
        assert f.get(["CA50"])["CA50"] != 99.0
        f.do_step(0.24, 0.12)  # an ignored call does not poison the instance
        assert f.get(["cycle"])["cycle"] == 3


@pytest.mark.parametrize("name, integer_parameter", [("RCCIEngine", "seed"), ("PSSC", "delay_cycles"),
                                                     ("DSMC", "delay_cycles")])
def test_a_wrong_typed_set_before_initialization_keeps_every_step_discarded(built, name, integer_parameter):
    """fmi2SetReal on an Integer parameter in initialization mode (what CoFmuPy 1.0.0 does) sets nothing:
    the logged promise holds, initialization does not clear it and every fmi2DoStep is discarded."""
    with FMUInstance(built(name)) as f:
        f.slave.setupExperiment(startTime=0.0)
        f.slave.enterInitializationMode()
        vr = f.variables[integer_parameter].valueReference
        f.slave.setReal([vr], [2.0])
        f.slave.exitInitializationMode()
        (error,) = _errors(f)
        assert "fmi2SetReal" in error and "every fmi2DoStep will return fmi2Discard" in error
        for _ in range(2):
            with pytest.raises(FMUError, match="DISCARD") as info:
                f.do_step(0.0, 0.12)
            assert "fmi2SetReal" in str(info.value)


@pytest.mark.parametrize("name", NAMES)
def test_a_restored_state_carries_its_time_and_mode(built, name):
    with FMUInstance(built(name)) as f:
        f.initialize()
        f.do_step(0.0, 0.12)
        f.do_step(0.12, 0.12)
        saved = f.slave.getFMUstate()
        f.do_step(0.24, 0.12)
        f.slave.setFMUstate(saved)
        with pytest.raises(FMUError, match="but the FMU is at t = 0.24 s"):
            f.do_step(0.36, 0.12)
        f.do_step(0.24, 0.12)
        f.slave.freeFMUstate(saved)
    with FMUInstance(built(name)) as fresh, FMUInstance(built(name)) as donor:
        before_init = donor.slave.serializeFMUstate(donor.slave.getFMUstate())
        donor.initialize()
        donor.do_step(0.0, 0.12)
        stepping = donor.slave.serializeFMUstate(donor.slave.getFMUstate())
        fresh.slave.setFMUstate(fresh.slave.deSerializeFMUstate(stepping))  # a fresh instance steps on
        fresh.do_step(0.12, 0.12)
        fresh.slave.setFMUstate(fresh.slave.deSerializeFMUstate(before_init))  # back before initialization
        with pytest.raises(FMUError, match="not allowed in state instantiated"):
            fresh.do_step(0.24, 0.12)
        fresh.initialize()
        fresh.do_step(0.0, 0.12)
        assert not _errors(fresh)[1:], fresh.log  # only the discarded step above logged an error


@pytest.mark.parametrize("sequence", sorted(p.name for p in REGRESSIONS.glob("*.json")))
def test_saved_fuzz_findings_no_longer_fail(built, sequence, capsys, tmp_path):
    fmu = built(sequence.split("-")[0])
    outcome = fuzz.replay(fmu, REGRESSIONS / sequence, timeout=30, log_path=tmp_path / "worker.log")
    out = capsys.readouterr().out
    assert outcome == "done", out
    # a time jump must not compute thousands of cycles in one doStep: every call after fmi2Instantiate is quick
    ms = [float(x) for x in re.findall(r"-> \w+ \(([0-9.]+) ms\)", out)[1:]]
    assert ms and max(ms) < 1000.0, max(ms)


def test_the_same_references_set_before_and_after_initialization_follow_each_state(built):
    """A host passes the same value references every time: a parameter and a preview input set together
    before initialization both take; after it the parameter is refused (named in the log) and the input
    still takes, read back in one get with attribute variables."""
    with FMUInstance(built("PSSC")) as f:
        names = ["N_e", "CA50_ref_preview[3]"]
        vrs = [f.variables[n].valueReference for n in names]
        f.slave.setupExperiment(startTime=0.0)
        f.slave.enterInitializationMode()
        f.slave.setReal(vrs, [1200.0, 7.0])
        f.slave.exitInitializationMode()
        assert f.get(names + ["IMEP_ref_preview[3]", "CA50"]) == {
            "N_e": 1200.0, "CA50_ref_preview[3]": 7.0, "IMEP_ref_preview[3]": float(f.variables["IMEP_ref"].start),
            "CA50": float(f.variables["CA50"].start)}
        mark = len(f.log)
        f.slave.setReal(vrs, [2000.0, 8.0])
        assert any("N_e may not be set in state stepComplete" in e for e in _errors(f, mark)), f.log[mark:]
        assert f.get(names) == {"N_e": 1200.0, "CA50_ref_preview[3]": 8.0}
        f.do_step(0.0, 0.1)                                 # refused, not a failure: the instance steps
