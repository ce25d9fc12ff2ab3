"""The native (C) RCCIEngine FMUs, FMI 2.0 and 3.0, driven as a user would.

Built once per session from the sources (``cosim.tools.native_build``). Every output must equal the
Python FMU's within 1e-9 relative: on 10,000 cycles of random inputs across and beyond the input box
(clamping and misfires included), with and without cyclic variability and measurement noise; on the
cycle clock (steps of several cycles, 1 ms steps); on every scenario of models/scenarios with our
controllers (against models/reference, the Python FMU's recorded runs, through ``rcci-cosim
regress``). Further: numpy's random stream bit for bit, a C host without Python, the win64 DLL
under wine, fmpy validation, the calling-sequence errors, FMU-state round trips, reproducible builds.

win64 checks skip without ``x86_64-w64-mingw32-gcc`` or ``wine``; with RCCI_REQUIRE_WIN64=1 they fail.
"""
from __future__ import annotations

import math
import os
import shutil
import struct
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description

import cfmu
from cosim.fmi.fmu_io import FMUInstance, sha256
from native_fuzz import asan_environment, fuzz_native, sanitized_build, sanitizer_reports
from cosim.tools import native_build as nb
from fmu_common.variables import value_references
from fmu_plant import engine_variables

ROOT = Path(__file__).resolve().parents[1]
HOSTS = Path(__file__).parent / "c_host"
PERIOD = 0.12  # [s] one cycle at the default 1000 rpm
RTOL = 1e-9
OUTPUTS = ("CA50", "IMEP", "T_soc", "P_soc", "SOC", "misfire", "cycle")
REAL_OUTPUTS = OUTPUTS[:5]
VARIABILITY = {"cv_CA50": 1.0, "cv_IMEP": 10.0, "noise_CA50": 0.5, "noise_IMEP": 5.0, "seed": 7}
SETTINGS = {"nominal": {}, "variability": VARIABILITY}
N_RANDOM = 10_000
REQUIRE_WIN64 = "RCCI_REQUIRE_WIN64"


def random_inputs(n: int, seed: int = 2026) -> list:
    """(SOI, FQ) per cycle, uniform over the input box and 5 % beyond it on each side (clamped)."""
    rng = np.random.default_rng(seed)
    return list(zip(rng.uniform(-4.5, 94.5, n).tolist(), rng.uniform(-3.0, 63.0, n).tolist()))


def run_cycles(path, parameters, inputs, h: float = PERIOD, steps_per_input: int = 1) -> np.ndarray:
    """Outputs after initialization, then after every step (rows), inputs set before each step."""
    rows, k = [], 0
    with FMUInstance(path) as fmu:
        fmu.initialize(0.0, parameters)
        rows.append([float(x) for x in fmu.get(OUTPUTS).values()])
        for soi, fq in inputs:
            fmu.set({"SOI": soi, "FQ": fq})
            for _ in range(steps_per_input):
                fmu.do_step(k * h, h)  # t_k = k h, never accumulated
                k += 1
                rows.append([float(x) for x in fmu.get(OUTPUTS).values()])
    return np.array(rows)


def max_relative_error(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per column: max |a - b| / max(|a|, |b|) (0 where equal)."""
    scale = np.maximum(np.abs(a), np.abs(b))
    return np.where(a == b, 0.0, np.abs(a - b) / np.where(scale > 0, scale, 1.0)).max(axis=0)


def assert_parity(python: np.ndarray, native: np.ndarray, label: str) -> None:
    assert python.shape == native.shape
    rel = max_relative_error(python, native)
    print(f"\n{label}: max relative error " + ", ".join(f"{n} {e:.2e}" for n, e in zip(OUTPUTS, rel)))
    assert np.all(rel <= RTOL), f"{label}: outputs differ by more than {RTOL} relative: {dict(zip(OUTPUTS, rel))}"


def win64_unavailable(reason: str):
    if os.environ.get(REQUIRE_WIN64) == "1":
        pytest.fail(f"{REQUIRE_WIN64}=1 but {reason}", pytrace=False)
    pytest.skip(reason)


@pytest.fixture(scope="session")
def native_fmus(native_build) -> dict:
    """FMI version -> the native RCCIEngine built from this checkout's sources (conftest.native_build)."""
    assert not native_build.warnings("RCCIEngine"), native_build.messages  # gcc and mingw compile it without a warning
    return {version: path for (name, version), path in native_build.fmus.items() if name == "RCCIEngine"}


@pytest.fixture(scope="session")
def python_random_runs(plant_fmu) -> dict:
    """setting -> the Python FMU's outputs on the random inputs (computed once)."""
    inputs = random_inputs(N_RANDOM)
    return {name: run_cycles(plant_fmu, parameters, inputs) for name, parameters in SETTINGS.items()}


@pytest.fixture(scope="session")
def c_compiler():
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler (cc or gcc) on PATH")
    return cc


def compile_host(compiler: str, source: Path, exe: Path, extra=()) -> Path:
    return cfmu.compile_host(compiler, source, exe, extra, includes=[nb.VENDOR])


# -- the vectorized exp and log ----------------------------------------------------------------------
def test_the_vectorized_functions_are_within_an_ulp_or_two_of_libm(c_compiler, tmp_path):
    """vec_math.h compiled with the build's flags: exp, expm1 of small arguments and log at most 1 ulp and expm1
    at most 2 ulp from libm over the engine's arguments, libm's answer outside the polynomials' range, the row sums equal to
    the plain sum in the same order, the same bits from the SSE2 and AVX2 variants."""
    check = compile_host(c_compiler, HOSTS / "vec_math_check.c", tmp_path / "vec_math_check",
                         [*nb.COMMON_FLAGS[1:], f"-I{nb.ENGINE}", "-lm"])
    words = subprocess.run([str(check)], capture_output=True, text=True, check=True).stdout.split()
    result = dict(zip(words[::2], map(float, words[1::2])))
    print("vec_math against libm:", result)
    assert result["exp"] <= 1.0 and result["expm1_small"] <= 1.0 and result["log"] <= 1.0, result
    assert result["expm1"] <= 2.0, result
    assert result["rows"] == 0 and result["special"] == 0 and result["variants"] == 0, result


# -- the random stream -----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def numpy_stream(c_compiler, tmp_path_factory) -> Path:
    return compile_host(c_compiler, HOSTS / "numpy_stream.c", tmp_path_factory.mktemp("stream") / "numpy_stream",
                        [str(nb.VENDOR / "numpy_random.c"), "-lm"])


@pytest.mark.parametrize("seed", [0, 1, 7, 12345, 2**31 - 1, 2**32 + 5])
def test_the_c_generator_draws_numpys_stream_bit_for_bit(numpy_stream, seed):
    n = 20_000
    lines = subprocess.run([str(numpy_stream), str(seed), str(n)], capture_output=True, text=True,
                           check=True).stdout.split()
    rng = np.random.default_rng(seed)
    state = rng.bit_generator.state["state"]
    assert lines[0] == f"{state['state']:032x}" and lines[1] == f"{state['inc']:032x}"
    expected = rng.standard_normal(n)
    drawn = np.array([struct.unpack("<d", bytes.fromhex(h)[::-1])[0] for h in lines[2:]])
    assert np.array_equal(drawn.view(np.uint64), expected.view(np.uint64))
    assert (np.abs(expected) > 3.6541528853610088).any()  # the ziggurat's tail branch ran too


# -- parity with the Python FMU --------------------------------------------------------------------
@pytest.mark.parametrize("fmi", ["2", "3"])
@pytest.mark.parametrize("setting", list(SETTINGS))
def test_random_inputs_match_the_python_fmu(native_fmus, python_random_runs, fmi, setting):
    python = python_random_runs[setting]
    native = run_cycles(native_fmus[fmi], SETTINGS[setting], random_inputs(N_RANDOM))
    misfires = python[1:, OUTPUTS.index("misfire")].mean()
    assert 0.05 < misfires < 0.95, f"the inputs should cover firing and misfiring cycles ({misfires:.0%} misfire)"
    assert_parity(python, native, f"FMI {fmi}.0, {N_RANDOM} random cycles, {setting} ({misfires:.0%} misfires)")


@pytest.mark.parametrize("fmi", ["2", "3"])
def test_the_wall_heat_limit_at_slow_speed_and_low_intake_pressure_matches_the_python_fmu(native_fmus, plant_fmu,
                                                                                           fmi):
    """300 rpm, 20 kPa intake: the rich (partly burning) cycles whose wall heat is cut to the charge's energy
    above the wall temperature, in the initialization's steady state at (SOI0, FQ0) and in the fueled steps."""
    conditions = {"PR": 0.0, "T_in": 395.0, "P_in": 20.0, "N_e": 300.0}
    inputs = [(40.0, 19.0), (40.0, 19.0), (0.0, 0.0), (20.0, 24.0), (90.0, 60.0)]
    python = run_cycles(plant_fmu, conditions, inputs, h=120.0 / 300.0)
    native = run_cycles(native_fmus[fmi], conditions, inputs, h=120.0 / 300.0)
    assert np.all(np.isfinite(python))
    assert_parity(python, native, f"FMI {fmi}.0, 300 rpm at 20 kPa intake")


@pytest.mark.parametrize("fmi", ["2", "3"])
@pytest.mark.parametrize("h, steps", [(3 * PERIOD, 1), (0.001, 600)], ids=["3-cycle steps", "1 ms steps"])
def test_the_cycle_clock_matches_the_python_fmu(native_fmus, plant_fmu, fmi, h, steps):
    """A step over several cycles runs them all; a 1 ms step holds the outputs until a cycle ends."""
    inputs = random_inputs(6, seed=5)
    python = run_cycles(plant_fmu, VARIABILITY, inputs, h, steps)
    native = run_cycles(native_fmus[fmi], VARIABILITY, inputs, h, steps)
    assert_parity(python, native, f"FMI {fmi}.0, steps of {h} s")
    assert int(native[-1, OUTPUTS.index("cycle")]) == math.floor(len(inputs) * steps * h / PERIOD + 1e-6)


def test_every_scenario_matches_the_python_reference(native_fmus, built, fmu_dir, tmp_path):
    """``rcci-cosim regress --baseline models/reference --plant <native>`` with every plant-driven signal
    within 1e-9 relative of the Python FMU's recorded runs (our pythonfmu PSSC and DSMC, as recorded:
    ``RCCI_FMUS=python`` for the controllers; every scenario)."""
    built("PSSC"), built("DSMC")
    tight = [f"{s}=0,{RTOL}" for s in ("CA50", "IMEP", "T_soc", "P_soc", "SOC", "CA50_adm", "IMEP_adm", "SOI", "FQ",
                                          "T_soc_est", "P_soc_est")]
    done = subprocess.run([sys.executable, "-m", "cosim", "regress", "--baseline", str(ROOT / "models" / "reference"),
                           "--plant", str(native_fmus["2"]), "--fmus", str(fmu_dir), "--report", str(tmp_path),
                           *(a for t in tight for a in ("--tolerance", t))],
                          capture_output=True, text=True, cwd=ROOT, timeout=600,
                          env={**os.environ, "RCCI_FMUS": "python"})
    print(done.stdout[-3000:])
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-2000:]
    assert "PASS: 12 of 12 runs" in done.stdout


# -- the model description ---------------------------------------------------------------------------
@pytest.mark.parametrize("fmi", ["2", "3"])
def test_fmpy_finds_no_problem(native_fmus, fmi):
    from fmpy.validation import validate_fmu

    assert list(validate_fmu(str(native_fmus[fmi]))) == []


@pytest.mark.parametrize("fmi", ["2", "3"])
def test_the_variables_are_the_python_fmus(native_fmus, plant_fmu, fmi):
    def table(path):
        md = read_model_description(str(path))
        def start(v):
            return str(v.start).lower() if v.type == "Boolean" else float(v.start)

        return md.modelName, {v.name: (v.valueReference, v.causality, v.variability, v.initial, v.unit,
                                       v.description, start(v)) for v in md.modelVariables if v.name != "time"}

    name, native = table(native_fmus[fmi])
    python_name, python = table(plant_fmu)
    assert name == python_name == "RCCIEngine"
    if fmi == "3":  # FMI 3.0 spells the types Float64/Int32 and writes variability for every variable
        python = {k: v[:2] + v[3:] for k, v in python.items()}
        native = {k: v[:2] + v[3:] for k, v in native.items()}
    assert native == python


def test_the_build_is_byte_reproducible(native_fmus, tmp_path):
    again = nb.build_native("RCCIEngine", "2", tmp_path / "RCCIEngine.fmu", echo=lambda _: None)
    assert sha256(again) == sha256(native_fmus["2"])
    names = zipfile.ZipFile(again).namelist()
    assert names == sorted(names) and "sources/engine.c" in names and "binaries/linux64/RCCIEngine.so" in names


# -- no Python, win64 ----------------------------------------------------------------------------------
def host_args(binary: str, guid: str, parameters=VARIABILITY) -> list:
    vr = value_references(engine_variables.VARIABLES)
    ints = {n for n, v in zip(vr, engine_variables.VARIABLES) if v.type == "Integer"}
    return [binary, guid, repr(PERIOD), "0,1", ",".join(str(vr[n]) for n in REAL_OUTPUTS), str(vr["misfire"]),
            str(vr["cycle"]), *(f"{'i' if n in ints else 'r'}:{vr[n]}={v!r}" for n, v in parameters.items())]


def parse_host(stdout: str) -> np.ndarray:
    return np.array([[float(x) for x in line.split()[1:]] for line in stdout.splitlines()])


@pytest.fixture(scope="module")
def unzipped(native_fmus, tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("native_unzipped")
    extract(str(native_fmus["2"]), str(folder))
    return folder


def test_a_c_host_without_python_runs_the_so(c_compiler, unzipped, native_fmus, plant_fmu, tmp_path):
    so = unzipped / "binaries" / "linux64" / "RCCIEngine.so"
    undefined = subprocess.run(["nm", "-D", "--undefined-only", str(so)], capture_output=True, text=True,
                               check=True).stdout
    assert "Py" not in undefined and "python" not in subprocess.run(["ldd", str(so)], capture_output=True,
                                                                     text=True).stdout.lower()
    host = compile_host(c_compiler, HOSTS / "native_host.c", tmp_path / "native_host", ["-ldl"])
    assert "python" not in subprocess.run(["ldd", str(host)], capture_output=True, text=True).stdout.lower()
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON") and k != "LD_PRELOAD"}
    inputs = random_inputs(200, seed=11)
    guid = read_model_description(str(native_fmus["2"])).guid
    done = subprocess.run([str(host), *host_args(str(so), guid)], capture_output=True, text=True, env=env,
                          input="".join(f"{s!r} {q!r}\n" for s, q in inputs), timeout=60)
    assert done.returncode == 0, done.stderr
    python = run_cycles(plant_fmu, VARIABILITY, inputs)[1:]
    assert_parity(python, parse_host(done.stdout), "C host without Python, 200 cycles")


def test_the_win64_dll_runs_under_wine_like_linux64(c_compiler, unzipped, native_fmus, tmp_path):
    mingw, wine = shutil.which(nb.MINGW), shutil.which("wine") or shutil.which("wine64")
    if mingw is None or wine is None:
        win64_unavailable(f"{nb.MINGW} or wine not on PATH (Debian: apt-get install gcc-mingw-w64-x86-64 wine64)")
    dll = unzipped / "binaries" / "win64" / "RCCIEngine.dll"
    assert dll.is_file(), "the FMU has no win64 binary although the cross compiler is here"
    imports = subprocess.run(["x86_64-w64-mingw32-objdump", "-p", str(dll)], capture_output=True, text=True,
                             check=True).stdout
    dlls = {line.split()[-1].lower() for line in imports.splitlines() if "DLL Name:" in line}
    assert dlls <= {"kernel32.dll", "msvcrt.dll"}, f"the DLL needs more than Windows' own DLLs: {dlls}"
    exe = compile_host(mingw, HOSTS / "native_host.c", tmp_path / "native_host.exe", ["-static"])
    linux = compile_host(c_compiler, HOSTS / "native_host.c", tmp_path / "native_host", ["-ldl"])
    guid = read_model_description(str(native_fmus["2"])).guid
    stdin = "".join(f"{s!r} {q!r}\n" for s, q in random_inputs(200, seed=11))
    windows_path = "Z:" + str(dll).replace("/", "\\")
    done = subprocess.run([wine, str(exe), *host_args(windows_path, guid)], input=stdin, capture_output=True,
                          text=True, env={**os.environ, "WINEDEBUG": "-all"}, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    so = unzipped / "binaries" / "linux64" / "RCCIEngine.so"
    reference = subprocess.run([str(linux), *host_args(str(so), guid)], input=stdin, capture_output=True,
                               text=True, check=True).stdout
    assert_parity(parse_host(reference), parse_host(done.stdout), "win64 under wine against linux64, 200 cycles")


# -- the FMI calls -----------------------------------------------------------------------------------
def status(fmu: FMUInstance, name: str, *args) -> int:
    return int(fmu.function(name)(fmu.component, *args))


def test_illegal_calls_and_bad_values_are_errors_naming_them(native_fmus):
    from ctypes import c_double, c_uint

    vr = value_references(engine_variables.VARIABLES)

    def set_real(fmu, name, value):
        return status(fmu, "fmi2SetReal", (c_uint * 1)(vr[name]), 1, (c_double * 1)(value))

    def last_log(fmu):
        return fmu.log[-1][1] if fmu.log else ""

    fmu = FMUInstance(native_fmus["2"])
    assert status(fmu, "fmi2DoStep", 0.0, PERIOD, 1) == 3
    assert "fmi2DoStep is not allowed in state instantiated" in last_log(fmu)
    fmu.close()

    fmu = FMUInstance(native_fmus["2"])
    assert status(fmu, "fmi2SetupExperiment", 0, 0.0, 0.0, 0, 0.0) == 0
    assert status(fmu, "fmi2EnterInitializationMode") == 0
    assert set_real(fmu, "N_e", -1.0) == 0
    assert status(fmu, "fmi2ExitInitializationMode") == 3
    assert "invalid parameter: N_e = -1" in last_log(fmu)
    fmu.close()

    fmu = FMUInstance(native_fmus["2"])
    fmu.initialize(0.0, {})
    assert set_real(fmu, "CA50", 1.0) == 3 and "CA50 may not be set in state stepComplete" in last_log(fmu)
    fmu.close()

    fmu = FMUInstance(native_fmus["2"])
    fmu.initialize(0.0, {})
    fmu.do_step(0.0, PERIOD)
    assert set_real(fmu, "SOI", math.nan) == 0
    assert status(fmu, "fmi2DoStep", PERIOD, PERIOD, 1) == 2
    assert "input SOI = nan at cycle 2: not a finite number" in last_log(fmu)
    assert status(fmu, "fmi2DoStep", 2 * PERIOD, PERIOD, 1) == 3  # stepFailed: only terminate, get, reset
    fmu.close()

    fmu = FMUInstance(native_fmus["2"])
    fmu.initialize(0.0, {})
    assert status(fmu, "fmi2GetReal", (c_uint * 1)(999), 1, (c_double * 1)()) == 3
    assert "value reference 999: no such variable" in last_log(fmu)
    fmu.close()

    fmu = FMUInstance(native_fmus["2"])
    fmu.initialize(0.0, {})
    assert status(fmu, "fmi2DoStep", 0.0, 1e9, 1) == 3  # 8.3e9 cycles: past the Integer output cycle
    assert "more than 2^31 - 1 cycles" in last_log(fmu)
    fmu.close()


def test_instances_share_nothing(native_fmus):
    """Several instances in one process, stepped in turn, each give their own single-instance run."""
    inputs = random_inputs(50, seed=3)
    alone = [run_cycles(native_fmus["2"], dict(VARIABILITY, seed=s), inputs) for s in (1, 2)]
    together = [FMUInstance(native_fmus["2"], instance_name=f"engine{s}") for s in (1, 2)]
    rows: list = [[], []]
    for i, fmu in enumerate(together):
        fmu.initialize(0.0, dict(VARIABILITY, seed=i + 1))
        rows[i].append([float(x) for x in fmu.get(OUTPUTS).values()])
    for k, (soi, fq) in enumerate(inputs):
        for i, fmu in enumerate(together):
            fmu.set({"SOI": soi, "FQ": fq})
            fmu.do_step(k * PERIOD, PERIOD)
            rows[i].append([float(x) for x in fmu.get(OUTPUTS).values()])
    for fmu in together:
        fmu.close()
    assert all(np.array_equal(np.array(r), a) for r, a in zip(rows, alone))
    assert not np.array_equal(alone[0], alone[1])


@pytest.mark.parametrize("fmi", ["2", "3"])
def test_a_saved_restored_or_serialized_state_gives_the_same_next_100_cycles(native_fmus, fmi):
    inputs = random_inputs(150, seed=9)
    fmu = FMUInstance(native_fmus[fmi])
    fmu.initialize(0.0, VARIABILITY)
    first, restored, deserialized = cfmu.state_round_trip(
        fmu, fmi, lambda k: (fmu.set({"SOI": inputs[k][0], "FQ": inputs[k][1]}), fmu.do_step(k * PERIOD, PERIOD)),
        lambda: fmu.get(OUTPUTS).values())
    fmu.close()
    assert first.view(np.uint64).tolist() == restored.view(np.uint64).tolist() == \
        deserialized.view(np.uint64).tolist()
    assert len(np.unique(first[:, 0])) > 50  # the cycles differ (inputs, variability, noise)


# -- fuzzing, also under AddressSanitizer + UBSan ---------------------------------------------------
@pytest.fixture(scope="module")
def sanitized_fmu(native_fmus, tmp_path_factory) -> Path:
    """The same sources built with -fsanitize=address,undefined (errors abort the host)."""
    return sanitized_build("RCCIEngine", tmp_path_factory.mktemp("asan"))


def test_fuzz_finds_nothing_and_illegal_calls_are_errors(native_fmus, tmp_path):
    fuzz_native(native_fmus["2"], 150, tmp_path)


def test_fuzz_under_sanitizers_finds_nothing(sanitized_fmu, tmp_path, monkeypatch):
    asan_environment(monkeypatch)
    fuzz_native(sanitized_fmu, 100, tmp_path)
    assert not sanitizer_reports(tmp_path / "RCCIEngine-worker.log")


@pytest.mark.slow
def test_fuzz_2000_sequences(native_fmus, tmp_path):
    fuzz_native(native_fmus["2"], 2000, tmp_path)


@pytest.mark.slow
def test_fuzz_2000_sequences_under_sanitizers(sanitized_fmu, tmp_path, monkeypatch):
    asan_environment(monkeypatch)
    fuzz_native(sanitized_fmu, 2000, tmp_path)
    assert not sanitizer_reports(tmp_path / "RCCIEngine-worker.log")
