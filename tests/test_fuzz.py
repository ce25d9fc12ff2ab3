"""rcci-cosim fuzz: seeded FMI call sequences in child processes (cosim/fuzz.py).

The CI fuzz of our three FMUs is small and seeded (a larger run on demand:
``rcci-cosim fuzz models/fmu/PSSC.fmu --sequences 2000``). A fault-injection
FMU (tests/fmus/cosimtest_faulty.py) shows that a crash, a hang and a NaN
output are found, saved and replayed.
"""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from cosim import fuzz
from cosim.fmu_io import read_description

FMU_SOURCES = Path(__file__).parent / "fmus"

#: sequences per FMU in CI; PSSC initializes slowly (terminal set, ~0.3 s), so it gets fewer
CI_SEQUENCES = {"RCCIEngine": 100, "DSMC": 100, "PSSC": 25}


@pytest.fixture(scope="module")
def faulty_fmu(tmp_path_factory):
    from pythonfmu.builder import FmuBuilder

    out = tmp_path_factory.mktemp("faulty")
    return Path(FmuBuilder.build_FMU(FMU_SOURCES / "cosimtest_faulty.py", dest=out))


@pytest.mark.parametrize("name", sorted(CI_SEQUENCES))
def test_ci_fuzz_of_our_fmus(built, name, tmp_path):
    """A seeded fuzz of each of our FMUs: every class runs, nothing crashes, hangs or goes non-finite."""
    r = fuzz.fuzz(built(name), sequences=CI_SEQUENCES[name], seed=7, timeout=60, out_dir=tmp_path)
    assert not r.findings, fuzz.format_report(r)
    assert r.children == 1
    for cls, s in r.stats.items():
        assert s.sequences == CI_SEQUENCES[name] // len(fuzz.CLASSES), cls
        assert s.calls > 5 * s.sequences, cls
    assert sum(s.illegal for s in r.stats.values()) > 0  # the illegal classes do make illegal calls


def test_sequences_are_reproducible_and_differ(built):
    target = fuzz.Target(read_description(built("RCCIEngine")))
    for cls in fuzz.CLASSES:
        a = fuzz.generate(target, cls, 3, 10)
        assert json.dumps(a) == json.dumps(fuzz.generate(target, cls, 3, 10))
        assert json.dumps(a) != json.dumps(fuzz.generate(target, cls, 4, 10))


def test_state_machine_follows_fmi2(built):
    """FMI 2.0 section 4.2.4: a few calls the table allows and forbids."""
    target = fuzz.Target(read_description(built("RCCIEngine")))
    soi = target.by_vr[("Real", 0)]
    m = fuzz.Machine(target)
    assert soi.name == "SOI"
    assert not m.legal(["step", 0.0, 0.12])            # doStep before initialization
    assert not m.legal(["get", "Real", [2]])            # get in instantiated
    assert m.legal(["set", "Real", [12], [1500.0]])     # a fixed parameter before initialization
    for call in (["setup", 0.0, None], ["enter"], ["exit"]):
        assert m.legal(call)
        m.after(call, 0, True)
    assert m.state == fuzz.STEP_COMPLETE
    assert not m.legal(["set", "Real", [12], [1500.0]])  # a fixed parameter while stepping
    assert not m.legal(["set", "Real", [2], [1.0]])      # an output
    assert not m.legal(["set", "Integer", [0], [1]])     # SOI is Real
    assert not m.legal(["get", "Real", [99]])            # unknown value reference
    assert not m.legal(["step", 0.0, 0.0]) and not m.legal(["step", 0.0, -0.12])
    assert not m.legal(["step", 0.5, 0.12])              # not the FMU's current time
    assert m.legal(["step", 0.0, 0.12])
    m.after(["step", 0.0, 0.12], 2, True)                # discarded
    assert m.state == fuzz.STEP_FAILED
    assert not m.legal(["step", 0.12, 0.12]) and m.legal(["get", "Real", [2]]) and m.legal(["terminate"])


@pytest.mark.parametrize("fault, kind", [("segv", "crash"), ("hang", "hang"), ("nan", "nonfinite")])
def test_fuzz_finds_saves_and_replays_a_fault(faulty_fmu, tmp_path, monkeypatch, capsys, fault, kind):
    monkeypatch.setenv("COSIMTEST_FAULT", fault)
    r = fuzz.fuzz(faulty_fmu, sequences=6, seed=1, timeout=3, out_dir=tmp_path, classes=("lifecycle",))
    assert r.failed and {f.kind for f in r.findings} == {kind}
    f = r.findings[0]
    assert f.call[0] == ("get" if kind == "nonfinite" else "step") and f.file.is_file()
    if kind == "nonfinite":
        assert f.detail.startswith("non-finite y after legal calls")
    if kind == "crash":
        assert "SIGSEGV" in f.detail and "fmi2DoStep" in f.detail
        assert len(r.findings) <= r.children <= len(r.findings) + 1  # a new child after each crash
    if kind == "hang":
        assert "fmi2DoStep did not return within 3 s" in f.detail
    saved = json.loads(f.file.read_text())
    assert saved["finding"]["kind"] == kind and saved["calls"] == fuzz.generate(
        fuzz.Target(read_description(faulty_fmu)), "lifecycle", 1, f.index)
    capsys.readouterr()
    assert fuzz.replay(faulty_fmu, f.file, timeout=3) == kind
    out = capsys.readouterr().out
    assert "fmi2DoStep" in out and f"outcome: {kind}" in out


def test_fuzz_without_fault_has_no_finding(faulty_fmu, tmp_path, monkeypatch):
    monkeypatch.delenv("COSIMTEST_FAULT", raising=False)
    r = fuzz.fuzz(faulty_fmu, sequences=10, seed=1, timeout=10, out_dir=tmp_path)
    assert not r.findings, fuzz.format_report(r)
    assert r.children == 1 and all(s.calls > 0 for s in r.stats.values())
    assert not list(tmp_path.glob("CosimTestFaulty-*-1-*.json"))
