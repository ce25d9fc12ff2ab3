"""The native PSSC, DSMC and PSSCplus FMUs (FMI 2.0 and 3.0) driven as a user drives them, against the Python FMUs.

Parity: SOI and FQ within 1e-6 and the same status every cycle. Both FMUs solve the same QP with DAQP at its
default tolerances (primal_tol 1e-6, dual_tol 1e-12) and the same floating-point flags, so they take the same
iterations: 1e-6 is the QP's primal tolerance, the bound a different active set could reach; the measured
differences are rounding (printed; docs/results/2026-12-22-native-controller-fmus.md).
"""
from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description

import cfmu
from cosim.fmi.fmu_io import FMUError, FMUInstance, sha256
from cosim.tools import native_build as nb
from fmu_common.variables import value_references
from fmu_controller.controller_variables import RUNTIME_PARAMETERS, native_variables
from fmu_controller.linear_model import LinearModel

ROOT = Path(__file__).resolve().parents[1]
HOSTS = ROOT / "tests" / "c_host"
PERIOD = 0.12  # s, one cycle at 1000 rpm
NAMES = ("PSSC", "DSMC", "PSSCplus")
ATOL = 1e-6
OUTPUTS = ("SOI", "FQ", "CA50_adm", "IMEP_adm", "T_soc_est", "P_soc_est", "status")
REQUIRE_WIN64 = "RCCI_REQUIRE_WIN64"


def targets(k: int, inadmissible: bool) -> tuple:
    """(CA50_ref, IMEP_ref) of cycle k: steps every 40 cycles; inadmissible: far outside what the engine reaches,
    and one implausible target (REF_REJECTED)."""
    if inadmissible:
        if k == 57:
            return 500.0, 99999.0
        return ((30.0, 1500.0), (-20.0, 50.0), (9.0, 1150.0))[(k // 30) % 3]
    return ((9.0, 550.0), (6.0, 450.0), (8.0, 640.0))[(k // 40) % 3]


def drive_inputs(n: int, inadmissible: bool, seed: int = 3) -> list:
    """Per cycle the controller's inputs: a noisy measurement near the target, the target and its preview
    (the targets of the next 10 cycles); a NaN measurement every 50 cycles (MEAS_REJECTED)."""
    rng = np.random.default_rng(seed)
    rows = []
    for k in range(n):
        ca50, imep = targets(k, inadmissible)
        row = {"CA50": 7.0 + rng.normal(0, 2), "IMEP": 550.0 + rng.normal(0, 40), "CA50_ref": ca50, "IMEP_ref": imep}
        if k % 50 == 49:
            row["CA50"] = math.nan
        for j in range(1, 11):
            row[f"CA50_ref_preview[{j}]"], row[f"IMEP_ref_preview[{j}]"] = targets(k + j, inadmissible)
        rows.append(row)
    return rows


#: scenario -> (inputs per cycle, parameters set before initialization)
SCENARIOS = {
    "steps": (drive_inputs(150, False), {}),
    "inadmissible_jacobi_no_preview": (drive_inputs(150, True), {"delay_cycles": 2, "preview": 0}),
}


def run(path, inputs, parameters) -> np.ndarray:
    """Outputs after initialization, then after every one-cycle step (rows)."""
    rows = []
    with FMUInstance(path) as fmu:
        fmu.initialize(0.0, parameters)
        rows.append([float(x) for x in fmu.get(OUTPUTS).values()])
        for k, row in enumerate(inputs):
            fmu.set(row)
            fmu.do_step(k * PERIOD, PERIOD)
            rows.append([float(x) for x in fmu.get(OUTPUTS).values()])
    return np.array(rows)


def assert_parity(python: np.ndarray, native: np.ndarray, label: str) -> None:
    assert python.shape == native.shape
    diff = np.abs(python[:, :2] - native[:, :2]).max(axis=0)
    print(f"\n{label}: max |SOI diff| {diff[0]:.2e} CAD, |FQ diff| {diff[1]:.2e} mg; statuses "
          f"{sorted({int(s) for s in python[:, 6]})}")
    assert np.all(diff <= ATOL), f"{label}: SOI/FQ differ by {diff}"
    assert python[:, 6].tolist() == native[:, 6].tolist(), f"{label}: status differs"


def win64_unavailable(reason: str):
    if os.environ.get(REQUIRE_WIN64) == "1":
        pytest.fail(f"{REQUIRE_WIN64}=1 but {reason}", pytrace=False)
    pytest.skip(reason)


#: the FMU the tests run under wine (built with its win64 DLL: conftest.NATIVE_WITH_WIN64)
WITH_WIN64 = ("PSSC", "2")


@pytest.fixture(scope="session")
def native_controllers(native_build) -> dict:
    """(name, FMI version) -> the native controller built from this checkout's sources (conftest.native_build)."""
    for name in NAMES:  # gcc and mingw compile them without a warning
        assert not native_build.warnings(name), native_build.messages
    return {key: path for key, path in native_build.fmus.items() if key[0] in NAMES}


@pytest.fixture(scope="session")
def python_runs(built) -> dict:
    """(name, scenario) -> the Python FMU's outputs (computed once)."""
    return {(name, s): run(built(name), *SCENARIOS[s]) for name in NAMES for s in SCENARIOS}


# -- parity ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("scenario", list(SCENARIOS))
@pytest.mark.parametrize("fmi", ["2", "3"])
@pytest.mark.parametrize("name", NAMES)
def test_the_native_controller_commands_what_the_python_fmu_commands(native_controllers, python_runs, name, fmi,
                                                                        scenario):
    native = run(native_controllers[name, fmi], *SCENARIOS[scenario])
    assert_parity(python_runs[name, scenario], native, f"{name} FMI {fmi}.0, {scenario}")
    if scenario != "steps":  # the scenario reaches the fallbacks and the rejections
        statuses = np.bitwise_or.reduce(native[:, 6].astype(int))
        assert statuses & 1 and statuses & 2, statuses


def test_status_bits_are_logged_naming_the_cycle_and_each_bit(native_controllers):
    fmu = FMUInstance(native_controllers["PSSC", "2"])
    fmu.initialize(0.0, {})
    fmu.set({"CA50": math.nan, "CA50_ref": 500.0})
    fmu.do_step(0.0, PERIOD)
    assert fmu.get(["status"]) == {"status": 3}
    assert "cycle 1: status 3: MEAS_REJECTED | REF_REJECTED" in fmu.log[-1][1]
    fmu.close()


def test_a_variant_built_with_a_setting_equals_the_python_fmu_set_so(built, tmp_path):
    """build_all(settings=...) makes the design constant FQ_min = 19 and delay_cycles starts at 2; it commands
    what the Python FMU commands with those parameters."""
    paths = nb.build_all(tmp_path, ["PSSC"], echo=lambda _: None, settings={"FQ_min": 19, "delay_cycles": 2})
    variables = {v.name: v for v in read_model_description(str(paths[0])).modelVariables}
    assert variables["FQ_min"].variability == "constant" and float(variables["FQ_min"].start) == 19.0
    assert variables["delay_cycles"].causality == "parameter" and int(variables["delay_cycles"].start) == 2
    inputs = SCENARIOS["steps"][0]
    python = run(built("PSSC"), inputs, {"FQ_min": 19.0, "delay_cycles": 2})
    for path in paths:
        assert_parity(python, run(path, inputs, {}), f"PSSC variant {path.parent.name}")
    assert python[1:, 1].min() >= 19.0


# -- fixed at build, socp ----------------------------------------------------------------------------
@pytest.mark.parametrize("fmi", ["2", "3"])
def test_setting_a_fixed_parameter_is_an_error_naming_the_build_command(native_controllers, fmi):
    fmu = FMUInstance(native_controllers["PSSC", fmi])
    with pytest.raises(FMUError):
        fmu.set({"FQ_min": 19.0})
    assert "rcci-cosim build --native --set controller.FQ_min=19" in fmu.log[-1][1]
    fmu.close()
    fmu = FMUInstance(native_controllers["PSSC", fmi])
    fmu.initialize(0.0, {"delay_cycles": 2, "preview": 3, "N_e": 1500.0})  # the run-time parameters are settable
    fmu.close()


@pytest.mark.parametrize("fmi", ["2", "3"])
def test_objective_socp_is_refused_at_run_time_as_python_only(native_controllers, fmi):
    fmu = FMUInstance(native_controllers["PSSC", fmi])
    fmu.initialize(0.0, {})
    assert fmu.get(["objective", "solver"]) == {"objective": "qp", "solver": "daqp"}
    with pytest.raises(FMUError):
        fmu.set({"objective": "socp"})
    assert "objective = socp (Clarabel's SOCP) is Python only" in fmu.log[-1][1]
    fmu.close()


def test_objective_socp_is_refused_at_build_time(tmp_path):
    with pytest.raises(ValueError, match="Python only"):
        nb.build_all(tmp_path, ["PSSC"], settings={"objective": "socp"})
    with pytest.raises(ValueError, match="no parameter N_typo"):
        nb.build_all(tmp_path, ["PSSC"], settings={"N_typo": 3})
    assert not list(tmp_path.rglob("*.fmu"))


def test_the_fixed_parameters_are_the_design_ones():
    fixed = nb.fixed_parameters("PSSCplus")
    assert {"N", "FQ_min", "lambda", "objective", "offset_free", "steady_map", "process_std[1]"} <= fixed
    assert not fixed & set(RUNTIME_PARAMETERS)


# -- the model description ---------------------------------------------------------------------------
@pytest.mark.parametrize("fmi", ["2", "3"])
@pytest.mark.parametrize("name", NAMES)
def test_fmpy_finds_no_problem_and_the_variables_are_the_python_fmus(native_controllers, built, name, fmi):
    from fmpy.validation import validate_fmu

    native_path = native_controllers[name, fmi]
    assert list(validate_fmu(str(native_path))) == []
    native, python = (read_model_description(str(p)) for p in (native_path, built(name)))
    assert native.modelName == python.modelName == name
    fixed = nb.fixed_parameters(name)
    py = {v.name: v for v in python.modelVariables}
    nv = {v.name: v for v in native.modelVariables if v.name != "time"}
    assert list(nv) == list(py)
    for n, v in nv.items():
        p = py[n]
        assert (v.valueReference, v.unit, v.description) == (p.valueReference, p.unit, p.description), n
        assert str(v.start).lower() == str(p.start).lower() or float(v.start) == float(p.start), n
        if n in fixed:
            assert (v.causality, v.variability) == ("local", "constant"), n
        else:
            assert v.causality == p.causality, n


def test_the_build_is_byte_reproducible(native_controllers, tmp_path):
    again = nb.build_native(*WITH_WIN64, tmp_path / "PSSC.fmu", echo=lambda _: None)
    assert sha256(again) == sha256(native_controllers[WITH_WIN64])
    names = zipfile.ZipFile(again).namelist()
    assert {"sources/design.c", "sources/daqp/LICENSE", "sources/rcci_law.c", "binaries/linux64/PSSC.so"} <= set(names)


def test_the_fmi3_build_description_gives_each_group_its_flags(native_controllers):
    text = zipfile.ZipFile(native_controllers["PSSC", "3"]).read("sources/buildDescription.xml").decode()
    assert 'compilerOptions="-O3 -DPROFILING -fassociative-math' in text  # DAQP as the daqp wheel compiles it
    assert "-ffp-contract=off" in text and '<SourceFile name="daqp/src/daqp.c"/>' in text


# -- a black-box design model ------------------------------------------------------------------------
def test_a_black_box_model_gives_nan_estimates(tmp_path):
    """``model=`` a model without T_soc/P_soc states (as an ARX model from linearize): T_soc_est and P_soc_est
    are NaN (initial calculated, no start), the description names the model, and it steps."""
    data = json.loads((ROOT / "models" / "rcci_linear.json").read_text())
    data.update(states=["CA50", "x2", "x3", "IMEP"], physical_states=False, process_std=[0.5, 0.1, 0.1, 5.0])
    for key in ("steady_state_map", "plant"):
        data.pop(key)
    model = tmp_path / "blackbox.json"
    model.write_text(json.dumps(data))
    LinearModel.from_json(model)
    paths = [nb.build_native("PSSC", v, p, ("linux",), echo=lambda _: None, model=model)
             for v, p in nb.native_paths(tmp_path / "out", "PSSC").items()]
    from fmpy.validation import validate_fmu

    assert [p for path in paths for p in validate_fmu(str(path))] == []
    md = read_model_description(str(paths[0]))
    assert "design model blackbox.json" in md.description
    variables = {v.name: v for v in md.modelVariables}
    assert variables["T_soc_est"].initial == "calculated" and variables["T_soc_est"].start is None
    rows = run(paths[1], SCENARIOS["steps"][0][:20], {})
    assert np.isnan(rows[:, 4]).all() and np.isnan(rows[:, 5]).all() and np.isfinite(rows[:, :2]).all()


# -- FMU state ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("fmi", ["2", "3"])
def test_a_saved_restored_or_serialized_state_gives_the_same_next_100_cycles(native_controllers, fmi):
    inputs = drive_inputs(150, True, seed=9)
    fmu = FMUInstance(native_controllers["PSSCplus", fmi])
    fmu.initialize(0.0, {"delay_cycles": 2})
    first, restored, deserialized = cfmu.state_round_trip(
        fmu, fmi, lambda k: (fmu.set(inputs[k]), fmu.do_step(k * PERIOD, PERIOD)),
        lambda: fmu.get(OUTPUTS[:-1]).values())
    fmu.close()
    assert first.view(np.uint64).tolist() == restored.view(np.uint64).tolist() == \
        deserialized.view(np.uint64).tolist()
    assert len(np.unique(first[:, 0])) > 50


def test_a_state_restores_into_an_instance_of_other_run_time_parameters(native_controllers):
    """A serialized state (delay_cycles 2) deserialized into an instance initialized with delay_cycles 1
    continues as the instance it was saved from."""
    path = native_controllers["PSSC", "2"]
    inputs = drive_inputs(60, False)
    a, b = FMUInstance(path), FMUInstance(path)
    a.initialize(0.0, {"delay_cycles": 2})
    b.initialize(0.0, {"delay_cycles": 1})
    for k in range(30):
        a.set(inputs[k])
        a.do_step(k * PERIOD, PERIOD)
    blob = a.slave.serializeFMUState(a.slave.getFMUState())
    b.slave.setFMUState(b.slave.deSerializeFMUstate(blob))
    for k in range(30, 60):
        for fmu in (a, b):
            fmu.set(inputs[k])
            fmu.do_step(k * PERIOD, PERIOD)
        assert a.get(["SOI", "FQ", "status"]) == b.get(["SOI", "FQ", "status"])
    assert b.get(["delay_cycles"]) == {"delay_cycles": 2}
    a.close(), b.close()


# -- no Python, win64 ----------------------------------------------------------------------------------
def host_args(binary: str, path: Path) -> list:
    md = read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    return [binary, md.guid, repr(PERIOD), ",".join(str(vr[n]) for n in ("CA50", "IMEP", "CA50_ref", "IMEP_ref")),
            ",".join(str(vr[n]) for n in OUTPUTS[:4]), "-", str(vr["status"])]


def host_stdin(inputs) -> str:
    return "".join(" ".join(repr(row[n]) for n in ("CA50", "IMEP", "CA50_ref", "IMEP_ref")) + "\n" for row in inputs)


def parse_host(stdout: str) -> np.ndarray:
    return np.array([[float(x) for x in line.split()[1:]] for line in stdout.splitlines()])


def host_columns(host: np.ndarray) -> np.ndarray:
    """The host's columns (SOI, FQ, CA50_adm, IMEP_adm, status) as :func:`run`'s (the estimates NaN)."""
    nan = np.full(len(host), math.nan)
    return np.column_stack([host[:, :4], nan, nan, host[:, 4]])


def compile_host(cc: str, exe: Path, extra=()) -> Path:
    return cfmu.compile_host(cc, HOSTS / "native_host.c", exe, extra)


@pytest.fixture(scope="module")
def unzipped(native_controllers, tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("native_controller_unzipped")
    extract(str(native_controllers["PSSC", "2"]), str(folder))
    return folder


#: the C host's inputs: no preview (the Python FMU's preview inputs stay at their start values, as the host's)
HOST_INPUTS = [{k: v for k, v in row.items() if "preview" not in k} for row in drive_inputs(200, True, seed=11)]


def test_a_c_host_without_python_runs_the_controller(unzipped, native_controllers, built, tmp_path):
    cc = shutil.which("cc") or shutil.which("gcc")
    so = unzipped / "binaries" / "linux64" / "PSSC.so"
    undefined = subprocess.run(["nm", "-D", "--undefined-only", str(so)], capture_output=True, text=True,
                               check=True).stdout
    assert "Py" not in undefined and "python" not in subprocess.run(["ldd", str(so)], capture_output=True,
                                                                     text=True).stdout.lower()
    host = compile_host(cc, tmp_path / "native_host", ["-ldl"])
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON") and k != "LD_PRELOAD"}
    done = subprocess.run([str(host), *host_args(str(so), native_controllers["PSSC", "2"])], capture_output=True,
                          text=True, env=env, input=host_stdin(HOST_INPUTS), timeout=60)
    assert done.returncode == 0, done.stderr
    python = run(built("PSSC"), HOST_INPUTS, {})[1:]
    assert_parity(python, host_columns(parse_host(done.stdout)), "C host without Python, 200 cycles")


def test_the_win64_dll_runs_under_wine_like_linux64(unzipped, native_controllers, tmp_path):
    mingw, wine = shutil.which(nb.MINGW), shutil.which("wine") or shutil.which("wine64")
    if mingw is None or wine is None:
        win64_unavailable(f"{nb.MINGW} or wine not on PATH (Debian: apt-get install gcc-mingw-w64-x86-64 wine64)")
    dll = unzipped / "binaries" / "win64" / "PSSC.dll"
    assert dll.is_file(), "the FMU has no win64 binary although the cross compiler is here"
    exe = compile_host(mingw, tmp_path / "native_host.exe", ["-static"])
    linux = compile_host(shutil.which("cc") or shutil.which("gcc"), tmp_path / "native_host", ["-ldl"])
    path = native_controllers["PSSC", "2"]
    stdin = host_stdin(HOST_INPUTS)
    done = subprocess.run([wine, str(exe), *host_args("Z:" + str(dll).replace("/", "\\"), path)], input=stdin,
                          capture_output=True, text=True, env={**os.environ, "WINEDEBUG": "-all"}, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    reference = subprocess.run([str(linux), *host_args(str(unzipped / "binaries" / "linux64" / "PSSC.so"), path)],
                               input=stdin, capture_output=True, text=True, check=True).stdout
    assert_parity(host_columns(parse_host(reference)), host_columns(parse_host(done.stdout)),
                  "win64 under wine against linux64, 200 cycles")


def test_native_variables_fix_every_parameter_but_the_run_time_ones():
    lm = LinearModel.from_json(ROOT / "fmu_controller" / "data" / "rcci_linear.json")
    table = native_variables(lm)
    vrs = value_references(table)
    assert vrs["CA50"] == 0 and [v.name for v in table if v.causality == "parameter" and not v.constant] == \
        list(RUNTIME_PARAMETERS)


# -- in our master -----------------------------------------------------------------------------------
def test_the_contract_takes_the_constants_and_run_refuses_another_value_naming_the_build(native_controllers,
                                                                                       plant_fmu, tmp_path, capsys):
    """validate finds no contract problem; a scenario that sets a fixed parameter to its own value runs (fig4a,
    FQ_min = 15), one that sets another (fig3, FQ_min = 19) is refused naming the variant's build command."""
    from cosim.cli.main import main
    from cosim.loop.contract import interface_problems

    path = native_controllers["PSSC", "2"]
    assert interface_problems(path, "controller") == []
    assert main(["run", "fig4a", "--plant", str(plant_fmu), "--controller", str(path), "--cycles", "5",
                 "--out", str(tmp_path / "own")]) == 0
    capsys.readouterr()
    assert main(["run", "fig3", "--plant", str(plant_fmu), "--controller", str(path), "--cycles", "5",
                 "--out", str(tmp_path / "other")]) == 2
    assert "rcci-cosim build --native --set controller.FQ_min=19.0" in capsys.readouterr().err


def test_build_native_set_refuses_socp_and_set_without_native(tmp_path, capsys):
    from cosim.cli.main import main

    assert main(["build", "--native", "--set", "controller.objective=socp", "--out", str(tmp_path)]) == 2
    assert "Python only" in capsys.readouterr().err
    assert main(["build", "--set", "controller.FQ_min=19", "--out", str(tmp_path)]) == 2
    assert "only with --native" in capsys.readouterr().err
    assert not list(tmp_path.rglob("*.fmu"))
