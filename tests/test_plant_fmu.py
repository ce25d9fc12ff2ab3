"""The built RCCIEngine FMU, driven through fmpy."""
from __future__ import annotations

import math
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from cosim.loop import contract
from cosim.fmi.fmu_io import FMUError, FMUInstance

PERIOD = 0.12  # s per cycle at the default 1000 rpm
OUTPUTS = ("CA50", "IMEP", "T_soc", "P_soc", "SOC", "misfire", "cycle")
SOI_BOX, FQ_BOX = (20.0, 60.0), (15.0, 24.0)


def operating_point(path):
    md = read_model_description(str(path))
    start = {v.name: v.start for v in md.modelVariables}
    return float(start["SOI"]), float(start["FQ"])


def run(path, inputs, parameters=None, h_cycles=1.0, initial=None):
    """Cycle-resolved outputs for per-cycle ``inputs`` [(SOI, FQ), ...].

    Steps of ``h_cycles`` cycles; outputs are recorded whenever the cycle
    counter advances (with multi-cycle steps, only every n-th cycle is seen).
    """
    rows = {}
    with FMUInstance(path, "plant") as fmu:
        if initial is not None:
            fmu.set({"SOI": initial[0], "FQ": initial[1]})
        fmu.initialize(0.0, parameters)
        h = h_cycles * PERIOD
        n_steps = int(round(len(inputs) / h_cycles))
        for i in range(n_steps):
            t = i * h
            k = min(int(math.floor(t / PERIOD + 1e-9)), len(inputs) - 1)
            fmu.set({"SOI": inputs[k][0], "FQ": inputs[k][1]})
            fmu.do_step(t, h)
            out = fmu.get(OUTPUTS)
            rows[out["cycle"]] = out
    return rows


def series(rows, name):
    return np.array([rows[k][name] for k in sorted(rows)], dtype=float)


# -- validation and interface --------------------------------------------------
def test_fmpy_validate_reports_no_problem(plant_fmu):
    assert validate_fmu(str(plant_fmu)) == []


def test_cli_validate_passes_and_checks_contract(plant_fmu):
    done = subprocess.run([sys.executable, "-m", "cosim", "validate", str(plant_fmu)], capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "0 problem(s)" in done.stdout
    md = read_model_description(str(plant_fmu))
    assert contract.interface_problems(md, "plant") == []
    assert contract.guess_contract(md) == "plant"


def test_cli_validate_fails_on_contract_mismatch(plant_fmu):
    done = subprocess.run([sys.executable, "-m", "cosim", "validate", str(plant_fmu), "--contract", "controller"],
                          capture_output=True, text=True)
    assert done.returncode == 1
    assert "controller contract: missing input CA50_ref (Real, CAD)" in done.stdout


def test_units_and_variabilities_in_model_description(plant_fmu):
    md = read_model_description(str(plant_fmu))
    v = {x.name: x for x in md.modelVariables}
    assert {u.name for u in md.unitDefinitions} >= {"CAD", "kPa", "K", "mg", "rpm"}
    assert (v["SOI"].unit, v["FQ"].unit, v["CA50"].unit, v["IMEP"].unit, v["T_soc"].unit) == ("CAD", "mg", "CAD", "kPa", "K")
    assert v["misfire"].variability == "discrete" and v["cycle"].variability == "discrete"
    assert v["seed"].variability == "fixed"
    assert all(u.dependencies == [] for u in md.outputs)  # no direct feedthrough: no false algebraic loop
    assert float(md.defaultExperiment.stepSize) == pytest.approx(PERIOD)


def test_output_start_values_are_the_steady_operating_point(plant_fmu):
    md = read_model_description(str(plant_fmu))
    start = {x.name: x.start for x in md.modelVariables}
    assert 2.0 <= float(start["CA50"]) <= 12.0
    assert 450.0 <= float(start["IMEP"]) <= 750.0
    with FMUInstance(plant_fmu) as fmu:
        fmu.initialize()
        before = fmu.get(["CA50", "IMEP", "T_soc", "P_soc"])
        fmu.do_step(0.0, PERIOD)
        after = fmu.get(["CA50", "IMEP", "T_soc", "P_soc"])
    for name in before:
        assert before[name] == pytest.approx(float(start[name]), rel=1e-9)
        assert after[name] == pytest.approx(before[name], rel=1e-6)  # already settled


def test_fmu_runs_on_its_bundled_code_only(plant_fmu, tmp_path):
    """A host with numpy but without our packages on its path runs the FMU."""
    script = textwrap.dedent(f"""
        import importlib.machinery, sys
        class Guard:  # refuse our packages from anywhere but the extracted FMU
            def find_spec(self, name, path=None, target=None):
                if name.split('.')[0] in ('fmu_plant', 'fmu_common', 'fmu_controller', 'cosim'):
                    spec = importlib.machinery.PathFinder.find_spec(name, path)
                    if spec is None or 'rcci_RCCIEngine_' not in (spec.origin or ''):
                        raise ImportError('not bundled: ' + name + ' from ' + str(spec and spec.origin))
                return None
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave
        sys.meta_path.insert(0, Guard())
        import tempfile
        d = tempfile.mkdtemp(prefix='rcci_RCCIEngine_')
        extract({str(plant_fmu)!r}, d)
        md = read_model_description(d)
        vr = {{v.name: v.valueReference for v in md.modelVariables}}
        s = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier='RCCIEngine', instanceName='x')
        s.instantiate(loggingOn=True); s.setupExperiment(startTime=0)
        s.enterInitializationMode(); s.exitInitializationMode(); s.doStep(0.0, 0.12)
        print('IMEP', s.getReal([vr['IMEP']])[0])
        print('BUNDLED', sys.modules['fmu_plant'].__file__.startswith(d))
        s.terminate(); s.freeInstance()
        sys.stdout.flush()
        import os; os._exit(0)  # skip pythonfmu 0.7's faulty exit-time finalizer (see cosim.fmi.fmu_io)
    """)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=tmp_path)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "BUNDLED True" in done.stdout
    assert float(done.stdout.split("IMEP")[1].split()[0]) > 400.0


# -- behaviour -----------------------------------------------------------------
def test_settles_within_20_cycles_inside_envelope(plant_fmu):
    soi0, fq0 = operating_point(plant_fmu)
    rows = run(plant_fmu, [(soi0, fq0)] * 40, initial=(SOI_BOX[1], FQ_BOX[1]))  # start from another steady state
    ca50, imep = series(rows, "CA50"), series(rows, "IMEP")
    assert abs(ca50[0] - ca50[-1]) > 0.1  # there was a transient to settle
    for x in (ca50, imep):
        assert np.all(np.abs(x[19:] - x[-1]) <= 1e-3 * max(1.0, abs(x[-1])))
    assert 2.0 <= ca50[-1] <= 12.0 and 450.0 <= imep[-1] <= 750.0


def steady(path, soi, fq, cycles=25):
    rows = run(path, [(soi, fq)] * cycles, initial=(soi, fq))
    return rows[max(rows)]


def test_sensitivities_over_the_input_box(plant_fmu):
    sois = np.linspace(*SOI_BOX, 3)
    fqs = np.linspace(*FQ_BOX, 3)
    d = 1.0
    signs = set()
    dca50_dfq = []
    for soi in sois:
        for fq in fqs:
            base = steady(plant_fmu, soi, fq)
            up_fq = steady(plant_fmu, soi, fq + d if fq < FQ_BOX[1] else fq - d)
            s_fq = (up_fq["IMEP"] - base["IMEP"]) / (d if fq < FQ_BOX[1] else -d)
            assert 25.0 <= s_fq <= 45.0, (soi, fq, s_fq)
            dca50_dfq.append((up_fq["CA50"] - base["CA50"]) / (d if fq < FQ_BOX[1] else -d))
            up_soi = steady(plant_fmu, soi + d if soi < SOI_BOX[1] else soi - d, fq)
            s_soi = (up_soi["CA50"] - base["CA50"]) / (d if soi < SOI_BOX[1] else -d)
            assert abs(s_soi) > 1e-3, (soi, fq, s_soi)
            signs.add(np.sign(s_soi))
    assert len(signs) == 1  # dCA50/dSOI keeps one sign over the box
    assert np.median(np.abs(dca50_dfq)) > 0.05  # FQ moves CA50 too (coupling)


def test_motored_cycle_is_a_misfire_not_an_error(plant_fmu):
    soi0, fq0 = operating_point(plant_fmu)
    rows = run(plant_fmu, [(soi0, fq0)] * 3 + [(soi0, 0.0)] * 3 + [(soi0, fq0)] * 3)
    assert [rows[k]["misfire"] for k in sorted(rows)] == [False] * 3 + [True] * 3 + [False] * 3
    assert rows[4]["IMEP"] < 100.0


def test_step_size_contract(plant_fmu):
    """h = 1 cycle, h = 5 cycles and h = 1 ms give the same cycle-resolved outputs."""
    soi0, fq0 = operating_point(plant_fmu)
    inputs = [(soi0, fq0)] * 5 + [(soi0 + 8, fq0 + 2)] * 5 + [(soi0 - 5, fq0 - 2)] * 5
    one = run(plant_fmu, inputs, h_cycles=1)
    five = run(plant_fmu, inputs, h_cycles=5)
    ms = run(plant_fmu, inputs, h_cycles=0.001 / PERIOD)
    assert sorted(one) == list(range(1, 16)) and sorted(five) == [5, 10, 15]
    assert sorted(ms) == list(range(0, 16))  # cycle 0: outputs held before the first cycle ends
    for k in range(1, 16):
        assert ms[k] == one[k]
    for k in (5, 10, 15):
        assert five[k] == one[k]


def test_same_seed_same_trajectory_other_seed_differs(plant_fmu):
    soi0, fq0 = operating_point(plant_fmu)
    par = {"cv_CA50": 2.0, "cv_IMEP": 25.0, "noise_CA50": 0.5, "noise_IMEP": 5.0}
    a = run(plant_fmu, [(soi0, fq0)] * 30, {**par, "seed": 1})
    b = run(plant_fmu, [(soi0, fq0)] * 30, {**par, "seed": 1})
    c = run(plant_fmu, [(soi0, fq0)] * 30, {**par, "seed": 2})
    assert a == b
    assert not np.allclose(series(a, "CA50"), series(c, "CA50"))


@pytest.mark.parametrize("cv_CA50, cv_IMEP", [(2.0, 25.0), (1.0, 10.0)])
def test_cyclic_variability_matches_its_parameters(plant_fmu, cv_CA50, cv_IMEP):
    soi0, fq0 = operating_point(plant_fmu)
    rows = run(plant_fmu, [(soi0, fq0)] * 1500, {"cv_CA50": cv_CA50, "cv_IMEP": cv_IMEP, "seed": 7})
    ca50, imep = series(rows, "CA50")[50:], series(rows, "IMEP")[50:]
    assert np.std(ca50) == pytest.approx(cv_CA50, rel=0.25)
    assert np.std(imep) == pytest.approx(cv_IMEP, rel=0.25)


def test_10000_random_cycles_no_exception_no_nan(plant_fmu):
    rng = np.random.default_rng(3)
    n = 10_000
    inputs = np.column_stack([rng.uniform(*SOI_BOX, n), rng.uniform(*FQ_BOX, n)])
    inputs[::97] = [0.0, 0.0]  # occasional extremes: SOI at TDC with no fuel,
    inputs[::89] = [90.0, 40.0]  # and a very early, rich injection
    with FMUInstance(plant_fmu) as fmu:
        fmu.initialize(0.0, {"cv_CA50": 2.0, "cv_IMEP": 25.0, "noise_CA50": 0.5, "noise_IMEP": 5.0})
        values = np.empty((n, 4))
        for k, (soi, fq) in enumerate(inputs):
            fmu.set({"SOI": soi, "FQ": fq})
            fmu.do_step(k * PERIOD, PERIOD)
            out = fmu.get(["CA50", "IMEP", "T_soc", "P_soc"])
            values[k] = list(out.values())
        assert fmu.get(["cycle"])["cycle"] == n
    assert np.isfinite(values).all()


# -- bad input -----------------------------------------------------------------
@pytest.mark.parametrize("name, value", [("SOI", float("nan")), ("FQ", float("inf")), ("FQ", float("-inf"))])
def test_non_finite_input_discards_the_step_naming_the_input(plant_fmu, name, value):
    with FMUInstance(plant_fmu) as fmu:
        fmu.initialize()
        fmu.do_step(0.0, PERIOD)
        fmu.set({name: value})
        with pytest.raises(FMUError) as err:
            fmu.do_step(PERIOD, PERIOD)
        assert err.value.status == 2  # fmi2Discard
        assert f"input {name} = {value!r}" in str(err.value)


@pytest.mark.parametrize("name, value, clamped", [("FQ", -3.0, 0.0), ("FQ", 75.0, 60.0), ("SOI", 120.0, 90.0),
                                                   ("SOI", -10.0, 0.0)])
def test_out_of_range_input_is_clamped_with_a_warning(plant_fmu, name, value, clamped):
    soi0, fq0 = operating_point(plant_fmu)
    reference = {"SOI": soi0, "FQ": fq0, name: clamped}
    expected = steady(plant_fmu, reference["SOI"], reference["FQ"], cycles=1)
    with FMUInstance(plant_fmu) as fmu:
        fmu.set({"SOI": reference["SOI"], "FQ": reference["FQ"]})
        fmu.initialize()
        fmu.set({name: value})
        fmu.do_step(0.0, PERIOD)
        assert fmu.get(["IMEP"])["IMEP"] == pytest.approx(expected["IMEP"], rel=1e-12)
        warnings = [text for label, text in fmu.log if label == "WARNING"]
    assert any(f"input {name} = {value:g}" in w and f"clamped to {clamped:g}" in w for w in warnings), warnings


@pytest.mark.parametrize("name, value", [
    ("N_e", 0.0), ("N_e", -1000.0), ("T_in", -5.0), ("P_in", 0.0), ("PR", 150.0), ("PR", float("nan")),
    ("cv_CA50", -1.0), ("noise_IMEP", float("inf")), ("T_in", float("nan")),
])
def test_invalid_parameter_is_logged_and_every_step_discarded(plant_fmu, name, value):
    with FMUInstance(plant_fmu) as fmu:
        fmu.initialize(0.0, {name: value})  # returns OK: no exception may reach pythonfmu (see fmu_common)
        assert any(label == "ERROR" and "invalid parameter" in text and name in text for label, text in fmu.log)
        for k in range(2):
            with pytest.raises(FMUError) as err:
                fmu.do_step(k * PERIOD, PERIOD)
            assert err.value.status == 2  # fmi2Discard
            assert "fmi2DoStep" in str(err.value) and name in str(err.value)
    with FMUInstance(plant_fmu) as fmu:  # the host survives and can run a new instance
        fmu.initialize()
        fmu.do_step(0.0, PERIOD)


@pytest.mark.parametrize("t, h", [(0.0, -PERIOD), (float("nan"), PERIOD), (0.0, float("nan"))],
                         ids=["negative-step", "nan-time", "nan-step"])
def test_invalid_step_is_discarded(plant_fmu, t, h):
    with FMUInstance(plant_fmu) as fmu:
        fmu.initialize()
        with pytest.raises(FMUError) as err:
            fmu.do_step(t, h)
        assert err.value.status == 2 and "invalid step" in str(err.value)
        fmu.do_step(0.0, PERIOD)  # the instance is still usable: a valid step after the discarded one runs
        assert fmu.get(["cycle"])["cycle"] == 1


def test_each_instance_gets_its_own_log_lines(plant_fmu, built):
    """fmpy's logger proxy is process-wide; our dispatcher routes by instance."""
    with FMUInstance(plant_fmu, "plant") as plant, FMUInstance(built("DSMC"), "ctrl") as ctrl:
        plant.initialize()
        ctrl.initialize()
        plant.set({"SOI": float("nan")})
        with pytest.raises(FMUError) as err:
            plant.do_step(0.0, PERIOD)
        assert "input SOI = nan" in str(err.value)  # the plant's own message is in its error
        assert any("input SOI = nan" in text for _, text in plant.log)
        assert not any("input SOI" in text for _, text in ctrl.log)


def test_cli_build_writes_a_valid_fmu(tmp_path):
    done = subprocess.run([sys.executable, "-m", "cosim", "build", "--only", "RCCIEngine", "--out", str(tmp_path)],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr
    assert (tmp_path / "RCCIEngine.fmu").is_file() and "built" in done.stdout
    assert validate_fmu(str(tmp_path / "RCCIEngine.fmu")) == []


def test_cli_demo_writes_csv_and_plot(plant_fmu, tmp_path):
    from fmpy.util import read_csv

    done = subprocess.run([sys.executable, "-m", "cosim", "demo", "--plant", str(plant_fmu), "--out", str(tmp_path)],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr
    csv, png = tmp_path / "openloop.csv", tmp_path / "openloop.png"
    assert str(csv) in done.stdout and str(png) in done.stdout
    assert png.stat().st_size > 10_000
    data = read_csv(str(csv))
    assert len(data) == 100 and list(data["cycle"][:3]) == [1, 2, 3]
    soi0, fq0 = operating_point(plant_fmu)
    assert data["SOI"][0] == soi0 and data["FQ"][0] == fq0  # the demo starts at the operating point
    assert 2.0 <= data["CA50"][0] <= 12.0 and 450.0 <= data["IMEP"][0] <= 750.0
    assert data["IMEP"][30] > data["IMEP"][10] + 50.0  # the +3 mg FQ step raises IMEP


def test_cli_reports_a_missing_fmu_in_one_line(tmp_path):
    done = subprocess.run([sys.executable, "-m", "cosim", "validate", str(tmp_path / "missing.fmu")],
                          capture_output=True, text=True)
    assert done.returncode == 2
    assert "no such file" in done.stderr and "Traceback" not in done.stderr


def test_initialization_and_a_state_restore_run_the_engine_with_the_instance_parameters():
    """The engine model runs with the instance's parameters (the slave class, no FMU binary): from
    initialization, and after a state restore under other parameters (as if another instance's were
    restored with their variables) rebuilt from those."""
    from fmu_plant.engine import OperatingConditions, RCCIEngineModel, Variability
    from fmu_plant.rcci_engine_fmu import RCCIEngine

    slave = RCCIEngine(instance_name="t")
    slave.PR, slave.N_e, slave.cv_CA50, slave.seed = 30.0, 1500.0, 1.0, 7

    def model(N_e, seed):
        return RCCIEngineModel(OperatingConditions(PR=30.0, T_in=slave.T_in, P_in=slave.P_in, N_e=N_e),
                               Variability(cv_CA50=1.0, cv_IMEP=slave.cv_IMEP, noise_CA50=slave.noise_CA50,
                                           noise_IMEP=slave.noise_IMEP, seed=seed))
    slave.initialize_model()
    state = slave.model_state()
    fresh = model(1500.0, 7)
    fresh.reset(slave.SOI, slave.FQ)
    period = 120.0 / 1500.0
    assert slave.advance(0.0, period) and slave.cycle == 1
    first = fresh.step(slave.SOI, slave.FQ)
    assert (slave.CA50, slave.IMEP) == (first.CA50, first.IMEP)
    slave.N_e, slave.seed, slave.cycle = 2000.0, 8, 0
    slave.restore_model_state(state)
    assert slave.advance(0.0, period) and slave.cycle == 1
    rebuilt, kept = model(2000.0, 8), model(1500.0, 7)
    for m in (rebuilt, kept):
        m.set_state(state["engine"])
    again, other = rebuilt.step(slave.SOI, slave.FQ), kept.step(slave.SOI, slave.FQ)
    assert (slave.CA50, slave.IMEP) == (again.CA50, again.IMEP) != (other.CA50, other.IMEP)
