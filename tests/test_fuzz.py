"""rcci-cosim fuzz: seeded FMI call sequences in child processes (cosim/tools/fuzz/).

The CI fuzz of our three FMUs is small and seeded (a larger run on demand:
``rcci-cosim fuzz models/fmu/PSSC.fmu --sequences 2000``). The C fault FMU of
tests/fault_fmu.py shows that a crash, a hang and a NaN output are found,
saved and replayed.
"""
from __future__ import annotations

import json
import subprocess
import sys

import pytest
from cfmu import Var, build_fmu, compiler
from fault_fmu import build_fault_fmu

from cosim.tools import fuzz
from cosim.fmi.fmu_io import read_description

#: sequences per FMU in CI; PSSC initializes slowly (terminal set, ~0.3 s), so it gets fewer
CI_SEQUENCES = {"RCCIEngine": 100, "DSMC": 100, "PSSC": 25}


@pytest.fixture(scope="module")
def fault_fmus(tmp_path_factory):
    """The C fault-injection controller FMU (tests/fault_fmu.py), faulting in its third fmi2DoStep; a gain."""
    if compiler() is None:
        pytest.skip("no C compiler")
    out = tmp_path_factory.mktemp("fault")
    fmus = {fault: build_fault_fmu(out / fault, fault, cycle=3) for fault in ("segfault", "hang", "nan")}
    # no fault at all (the fault FMU's tunable `fault` parameter is one the fuzz may set)
    fmus["none"] = build_fmu(out / "none", "Gain", [Var("u", "input", start=1.0), Var("k", "parameter", start=2.0),
                                                    Var("y", "output", start=2.0)],
                             init="v[2] = isfinite(v[1] * v[0]) ? v[1] * v[0] : 0.0;",
                             step="v[2] = isfinite(v[1] * v[0]) ? v[1] * v[0] : 0.0; return 0;")
    return fmus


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


def test_fuzz_command_reports_the_crash_of_the_crashing_fmu_and_exits_1(fault_fmus, tmp_path):
    """The acceptance command, as a user types it, on the C FMU that segfaults."""
    fmu = fault_fmus["segfault"]
    done = subprocess.run([sys.executable, "-m", "cosim", "fuzz", str(fmu), "--sequences", "3", "--seed", "0",
                           "--timeout", "10", "--out", str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 1, (done.stdout, done.stderr)
    assert "FINDING crash" in done.stdout and "killed by SIGSEGV in fmi2DoStep" in done.stdout, done.stdout
    saved = sorted(tmp_path.glob("FaultController-*-0-*.json"))
    assert saved and json.loads((tmp_path / "fuzz.json").read_text())["findings"]
    replayed = subprocess.run([sys.executable, "-m", "cosim", "fuzz", str(fmu), "--replay", str(saved[0])],
                              capture_output=True, text=True, timeout=120)
    assert replayed.returncode == 1 and "CRASH: the host killed by SIGSEGV in fmi2DoStep" in replayed.stdout


@pytest.mark.parametrize("fault, kind", [("segfault", "crash"), ("hang", "hang"), ("nan", "nonfinite")])
def test_fuzz_finds_saves_and_replays_a_fault(fault_fmus, tmp_path, capsys, fault, kind):
    fmu = fault_fmus[fault]
    r = fuzz.fuzz(fmu, sequences={"crash": 3, "hang": 2}.get(kind, 6), seed=1, timeout=3, out_dir=tmp_path,
                  classes=("lifecycle",))
    assert r.failed and {f.kind for f in r.findings} == {kind}, fuzz.format_report(r)
    f = r.findings[0]
    assert f.call[0] == ("get" if kind == "nonfinite" else "step") and f.file.is_file()
    if kind == "crash":
        assert "SIGSEGV" in f.detail and "fmi2DoStep" in f.detail
        assert len(r.findings) <= r.children <= len(r.findings) + 1  # a new child after each crash
    if kind == "hang":
        assert "fmi2DoStep did not return within 3 s" in f.detail
    if kind == "nonfinite":
        assert f.detail.startswith("non-finite SOI after legal calls")
    saved = json.loads(f.file.read_text())
    regenerated = fuzz.generate(fuzz.Target(read_description(fmu)), "lifecycle", 1, f.index)
    assert saved["finding"]["kind"] == kind and json.dumps(saved["calls"]) == json.dumps(regenerated)
    capsys.readouterr()
    assert fuzz.replay(fmu, f.file, timeout=3) == kind
    out = capsys.readouterr().out
    assert "fmi2DoStep" in out and f"outcome: {kind}" in out


def test_fuzz_without_fault_has_no_finding(fault_fmus, tmp_path):
    r = fuzz.fuzz(fault_fmus["none"], sequences=10, seed=1, timeout=10, out_dir=tmp_path)
    assert not r.findings, fuzz.format_report(r)
    assert r.children == 1 and all(s.calls > 0 for s in r.stats.values())
    assert not list(tmp_path.glob("Gain-*-1-*.json"))


def test_fuzz_refuses_an_fmi3_fmu(tmp_path):
    if compiler() is None:
        pytest.skip("no C compiler")
    fmu = build_fmu(tmp_path, "Gain3", [Var("u", "input", start=1.0), Var("y", "output", start=2.0)],
                    init="v[1] = 2 * v[0];", step="v[1] = 2 * v[0]; return 0;", fmi_version="3.0")
    done = subprocess.run([sys.executable, "-m", "cosim", "fuzz", str(fmu), "--sequences", "2"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and "covers FMI 2.0 co-simulation FMUs only" in done.stderr


def test_the_worker_leaves_our_fmus_their_bundled_modules():
    """The fuzz (parent and worker) imports nothing of fmu_*: a pythonfmu FMU of an older build loaded in the
    worker would otherwise run this checkout's modules of the same name instead of its own."""
    done = subprocess.run([sys.executable, "-c", "import sys, cosim.tools.fuzz, cosim.cli.main; "
                           "print(sorted(m for m in sys.modules if m.startswith('fmu_')))"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and done.stdout.strip() == "[]", (done.stdout, done.stderr)


def test_an_interrupted_fuzz_keeps_its_table_and_exits_130(fault_fmus, tmp_path):
    import signal
    import time

    proc = subprocess.Popen([sys.executable, "-m", "cosim", "fuzz", str(fault_fmus["none"]), "--sequences", "100000",
                             "--out", str(tmp_path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    summary = tmp_path / "fuzz.json"
    deadline = time.monotonic() + 120
    while not summary.is_file() and time.monotonic() < deadline:  # written after the first 20 sequences
        time.sleep(0.1)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, (out, err)
    data = json.loads(summary.read_text())
    assert data["interrupted"] and 20 <= data["done"] < 100000
    assert f"{data['done']} of 100000 sequences (interrupted)" in out
    assert sum(c["sequences"] for c in data["classes"].values()) == data["done"]


@pytest.mark.parametrize("content", ['{"fmu": "x.fmu", "sequences": 3}', "not json"], ids=["summary", "text"])
def test_replay_of_a_file_that_is_no_sequence_exits_2_with_one_line(plant_fmu, tmp_path, content):
    """--replay of fuzz.json (the table, not a sequence) was a KeyError traceback with exit 1."""
    bad = tmp_path / "fuzz.json"
    bad.write_text(content)
    done = subprocess.run([sys.executable, "-m", "cosim", "fuzz", str(plant_fmu), "--replay", str(bad)],
                          capture_output=True, text=True)
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip() == f"error: {bad}: not a saved fuzz sequence (a JSON file with \"calls\", " \
                                  "as <out>/<FMU>-<class>-<seed>-<index>.json)", done.stderr
