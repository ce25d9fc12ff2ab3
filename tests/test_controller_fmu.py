"""The built PSSC and DSMC FMUs, in closed loop with the built plant FMU.

A small Gauss-Seidel loop through fmpy: the plant runs cycle k with u(k),
then the controller reads y(k) and returns u(k+1).
"""
from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from cosim.loop import contract
from cosim.fmi.fmu_io import FMUError, FMUInstance
from fmu_controller.controller import Status

PERIOD = 0.12
CONTROLLER_OUT = ("SOI", "FQ", "CA50_adm", "IMEP_adm", "T_soc_est", "P_soc_est", "status", "solve_time")
PLANT_OUT = ("CA50", "IMEP", "T_soc", "P_soc", "misfire")


@pytest.fixture(scope="module", params=["PSSC", "DSMC"])
def controller_fmu(request, built):
    return built(request.param)


@pytest.fixture(scope="module")
def pssc_fmu(built):
    return built("PSSC")


def closed_loop(plant_fmu, controller_fmu, refs, controller_par=None, plant_par=None, h_cycles=1.0):
    """Per-cycle rows of a Gauss-Seidel loop; ``refs`` = [(CA50_ref, IMEP_ref)] per cycle."""
    rows = []
    with FMUInstance(plant_fmu, "plant") as plant, FMUInstance(controller_fmu, "controller") as ctrl:
        ctrl.initialize(0.0, controller_par)
        u = ctrl.get(["SOI", "FQ"])
        plant.set(u)
        plant.initialize(0.0, plant_par)
        h = h_cycles * PERIOD
        steps_per_cycle = int(round(1.0 / h_cycles)) if h_cycles < 1 else 1
        for k, (ca50_ref, imep_ref) in enumerate(refs):
            for j in range(steps_per_cycle):
                t = (k * steps_per_cycle + j) * h
                plant.set(u)
                plant.do_step(t, h)
                y = plant.get(PLANT_OUT)
                ctrl.set({"CA50": y["CA50"], "IMEP": y["IMEP"], "CA50_ref": ca50_ref, "IMEP_ref": imep_ref})
                ctrl.do_step(t, h)
                out = ctrl.get(CONTROLLER_OUT)
                u = {"SOI": out["SOI"], "FQ": out["FQ"]}
            rows.append({**y, **out, "CA50_ref": ca50_ref, "IMEP_ref": imep_ref, "u_applied": dict(u)})
        log = ctrl.log
    return rows, log


def column(rows, name):
    return np.array([r[name] for r in rows], dtype=float)


def test_controller_fmus_validate(controller_fmu):
    assert validate_fmu(str(controller_fmu)) == []
    md = read_model_description(str(controller_fmu))
    assert contract.interface_problems(md, "controller") == []
    status = next(v for v in md.modelVariables if v.name == "status").description   # every bit by name
    assert status == "bit set, 0 = normal: " + ", ".join(f"{int(Status[n])} {n}" for n in (
        "MEAS_REJECTED", "REF_REJECTED", "FALLBACK_SHIFTED", "FALLBACK_DSMC", "SATURATED", "ESTIMATE_RESET",
        "INTERNAL_ERROR"))
    done = subprocess.run([sys.executable, "-m", "cosim", "validate", str(controller_fmu)], capture_output=True, text=True)
    assert done.returncode == 0 and "0 problem(s)" in done.stdout, done.stdout + done.stderr


def test_output_start_values_are_the_operating_point_inputs(controller_fmu, plant_fmu):
    ctrl = {v.name: v.start for v in read_model_description(str(controller_fmu)).modelVariables}
    plant = {v.name: v.start for v in read_model_description(str(plant_fmu)).modelVariables}
    assert float(ctrl["SOI"]) == pytest.approx(float(plant["SOI"]))
    assert float(ctrl["FQ"]) == pytest.approx(float(plant["FQ"]))


def test_pssc_follows_a_simultaneous_step_without_overshoot(plant_fmu, pssc_fmu):
    start = (5.6, 600.0)
    target = (8.0, 680.0)
    rows, _ = closed_loop(plant_fmu, pssc_fmu, [start] * 10 + [target] * 40)
    for name, i in (("CA50", 0), ("IMEP", 1)):
        y = column(rows, name)[10:]
        step = target[i] - start[i]
        overshoot = max(0.0, (y.max() - target[i]) / step)
        assert overshoot < 0.05, (name, overshoot)
        assert abs(y[-1] - target[i]) < 0.35 * abs(step), (name, y[-1])  # it got there (linearisation error remains)
    soi, fq = column(rows, "SOI"), column(rows, "FQ")
    assert soi.min() >= 20.0 - 1e-7 and soi.max() <= 60.0 + 1e-7
    assert fq.min() >= 15.0 - 1e-7 and fq.max() <= 24.0 + 1e-7
    assert set(column(rows, "status")) == {0.0}
    assert np.all(column(rows, "solve_time") > 0.0)


def test_unreachable_imep_target_settles_at_the_lowest_reachable_imep(plant_fmu, pssc_fmu):
    """Paper Fig. 3: with FQ_min = 19 mg a low IMEP target is not admissible."""
    rows, _ = closed_loop(plant_fmu, pssc_fmu, [(5.6, 600.0)] * 5 + [(8.0, 520.0)] * 40, {"FQ_min": 19.0})
    imep_adm, imep, fq = column(rows, "IMEP_adm"), column(rows, "IMEP"), column(rows, "FQ")
    assert np.all(fq >= 19.0 - 1e-7)
    # the bound is active, up to the lambda-contraction (0.99) of the terminal set's steady states
    assert fq[-1] - 19.0 <= (1.0 - 0.99) * (24.0 - 19.0) + 1e-6
    # the lowest IMEP reachable at the CA50 it holds: the plant at FQ = FQ_min and the final SOI
    with FMUInstance(plant_fmu) as plant:
        plant.set({"SOI": rows[-1]["SOI"], "FQ": 19.0})
        plant.initialize()
        lowest = plant.get(["IMEP"])["IMEP"]
    assert np.ptp(imep_adm[-10:]) < 0.5  # settled
    assert imep_adm[-1] == pytest.approx(lowest, abs=0.01 * lowest)
    assert imep[-1] == pytest.approx(imep_adm[-1], abs=0.01 * imep_adm[-1])  # IMEP follows it


def test_kalman_estimates_follow_the_plant_states(plant_fmu, pssc_fmu):
    rng = np.random.default_rng(5)
    refs = []
    for _ in range(12):  # piecewise-constant random targets inside the envelope
        refs += [(float(rng.uniform(4.0, 9.0)), float(rng.uniform(540.0, 690.0)))] * 10
    rows, _ = closed_loop(plant_fmu, pssc_fmu, refs)
    for name in ("T_soc", "P_soc"):
        true, est = column(rows, name), column(rows, f"{name}_est")
        rms = float(np.sqrt(np.mean((est - true) ** 2)))
        corr = float(np.corrcoef(true, est)[0, 1])
        print(f"{name}: RMS estimation error {rms:.3g} ({rms / true.mean():.2%} of the mean), "
              f"std of the true signal {np.std(true):.3g}, correlation {corr:.3f}")
        assert rms < 0.01 * true.mean(), (name, rms)
        assert corr > 0.8, (name, corr)


def test_one_ms_steps_give_the_same_commands_as_cycle_steps(plant_fmu, pssc_fmu):
    refs = [(5.6, 600.0)] * 4 + [(7.5, 650.0)] * 6
    cycle, _ = closed_loop(plant_fmu, pssc_fmu, refs)
    ms, _ = closed_loop(plant_fmu, pssc_fmu, refs, h_cycles=0.001 / PERIOD)
    for a, b in zip(cycle, ms):
        for name in ("CA50", "IMEP", "SOI", "FQ", "CA50_adm", "IMEP_adm"):
            assert a[name] == pytest.approx(b[name], rel=1e-12, abs=1e-12), name


def test_bounds_set_before_initialization_are_respected(plant_fmu, pssc_fmu):
    rows, _ = closed_loop(plant_fmu, pssc_fmu, [(5.6, 750.0)] * 20, {"FQ_max": 20.5, "SOI_max": 50.0})
    assert column(rows, "FQ").max() <= 20.5 + 1e-7 and column(rows, "SOI").max() <= 50.0 + 1e-7
    assert column(rows, "IMEP_adm")[-1] < 700.0  # 750 kPa is not admissible with 20.5 mg


def test_nan_measurement_is_reported_not_fatal(plant_fmu, controller_fmu):
    with FMUInstance(controller_fmu) as ctrl:
        ctrl.initialize()
        ctrl.set({"CA50": float("nan"), "IMEP": 600.0, "CA50_ref": 6.0, "IMEP_ref": 600.0})
        ctrl.do_step(0.0, PERIOD)
        out = ctrl.get(CONTROLLER_OUT)
    assert int(out["status"]) & Status.MEAS_REJECTED
    assert all(math.isfinite(out[n]) for n in ("SOI", "FQ", "CA50_adm", "IMEP_adm", "T_soc_est", "P_soc_est"))
    assert 20.0 <= out["SOI"] <= 60.0 and 15.0 <= out["FQ"] <= 24.0
    assert any("measurement rejected" in text for _, text in ctrl.log)


@pytest.mark.parametrize("name, value", [
    ("beta_CA50", 1.5), ("FQ_min", 30.0), ("N", 0), ("lambda", 1.0), ("N_e", 0.0), ("objective", "lp"),
    ("IMEP_max", float("nan")),
])
def test_invalid_parameter_is_logged_and_steps_discarded(controller_fmu, name, value):
    with FMUInstance(controller_fmu) as ctrl:
        ctrl.initialize(0.0, {name: value})
        assert any(label == "ERROR" and "invalid parameter" in text for label, text in ctrl.log), ctrl.log
        with pytest.raises(FMUError) as err:
            ctrl.do_step(0.0, PERIOD)
        assert err.value.status == 2
        shown = "lam" if name == "lambda" else name
        assert shown in str(err.value)


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
def test_diverged_estimate_in_a_restored_state_resets_the_estimate(controller_fmu):
    """Through FMI: a serialized FMU state whose filter prior is 1e200 K (a diverged estimate) is
    restored; the next doStep reports ESTIMATE_RESET (filter reset) with a finite command inside the box,
    publishes the operating-point estimate, and the cycle after it is normal again."""
    import json

    with FMUInstance(controller_fmu, "controller") as ctrl:
        ctrl.initialize(0.0)
        ref = {"CA50": 7.0, "IMEP": 560.0, "CA50_ref": 8.0, "IMEP_ref": 600.0}
        for k in range(3):
            ctrl.set(ref)
            ctrl.do_step(k * PERIOD, PERIOD)
        held = ctrl.get(["SOI", "FQ"])
        x0 = ctrl.get(["T_soc_est", "P_soc_est"])
        state = json.loads(bytes(ctrl.slave.serializeFMUstate(ctrl.slave.getFMUstate())).decode())
        state["internal"]["controller"]["kf"]["x_prior"][1] = 1e200
        ctrl.slave.setFMUstate(ctrl.slave.deSerializeFMUstate(json.dumps(state).encode()))
        ctrl.set(ref)
        ctrl.do_step(3 * PERIOD, PERIOD)
        out = ctrl.get(CONTROLLER_OUT)
        assert out["status"] & Status.ESTIMATE_RESET and not out["status"] & Status.INTERNAL_ERROR, out
        assert (out["SOI"], out["FQ"]) == (held["SOI"], held["FQ"])       # command held
        op = read_model_description(str(controller_fmu))
        start = {v.name: float(v.start) for v in op.modelVariables if v.name in ("T_soc_est", "P_soc_est")}
        assert out["T_soc_est"] == pytest.approx(start["T_soc_est"]) != x0["T_soc_est"]
        ctrl.set(ref)
        ctrl.do_step(4 * PERIOD, PERIOD)
        assert not ctrl.get(["status"])["status"] & Status.ESTIMATE_RESET


def test_process_noise_per_state_is_a_parameter_starting_at_the_model_defaults(plant_fmu, pssc_fmu):
    from fmpy import read_model_description

    variables = {v.name: v for v in read_model_description(str(pssc_fmu)).modelVariables}
    params = [variables[f"process_std[{j}]"] for j in range(1, 5)]
    assert [float(v.start) for v in params] == [0.0, 5.0, 20.0, 0.0]
    assert [v.causality for v in params] == ["parameter"] * 4 and [v.unit for v in params] == ["CAD", "K", "kPa", "kPa"]
    refs = [(5.6, 600.0)] * 3 + [(7.5, 650.0)] * 5
    default, _ = closed_loop(plant_fmu, pssc_fmu, refs)
    quiet, _ = closed_loop(plant_fmu, pssc_fmu, refs, controller_par={"process_std[2]": 0.5, "process_std[3]": 2.0})
    assert column(quiet, "T_soc_est")[-1] != column(default, "T_soc_est")[-1]
