"""FMU state save/restore through fmpy: fmi2GetFMUstate/SetFMUstate and serialization.

Acceptance: save at cycle 20, run to 40, restore, rerun to 40: bit-identical outputs, for each FMU,
directly and through fmi2SerializeFMUstate/DeSerializeFMUstate (also into fresh instances). The plant
runs with cyclic variability and measurement noise on, so its random generator is part of the test.
"""
from __future__ import annotations

import numpy as np
import pytest
from fmpy import read_model_description

from cosim.fmi.fmu_io import FMUError, FMUInstance

PERIOD = 0.12
PLANT_OUT = ("CA50", "IMEP", "T_soc", "P_soc", "SOC", "misfire", "cycle")
CTRL_OUT = ("SOI", "FQ", "CA50_adm", "IMEP_adm", "T_soc_est", "P_soc_est", "status")
PLANT_PAR = {"cv_CA50": 1.0, "cv_IMEP": 15.0, "noise_CA50": 0.3, "noise_IMEP": 5.0, "seed": 11}


def target(k):
    """CA50 7 CAD; IMEP 600 -> 680 kPa at cycle 25 (a step between save and end) -> 560 at 33."""
    return 7.0, 600.0 if k < 25 else (680.0 if k < 33 else 560.0)


class Loop:
    """Gauss-Seidel loop of plant and controller FMU instances; ``u`` is the command for the next cycle."""

    def __init__(self, plant_fmu, ctrl_fmu, ctrl_par, plant_par=PLANT_PAR):
        self.plant = FMUInstance(plant_fmu, "plant")
        self.ctrl = FMUInstance(ctrl_fmu, "controller")
        self.ctrl.initialize(0.0, ctrl_par)
        self.u = self.ctrl.get(["SOI", "FQ"])
        self.plant.set(self.u)
        self.plant.initialize(0.0, plant_par)

    def run(self, k0, k1):
        rows = []
        for k in range(k0 + 1, k1 + 1):
            t = (k - 1) * PERIOD
            self.plant.set(self.u)
            self.plant.do_step(t, PERIOD)
            y = self.plant.get(PLANT_OUT)
            ca50_ref, imep_ref = target(k + 1)
            self.ctrl.set({"CA50": y["CA50"], "IMEP": y["IMEP"], "CA50_ref": ca50_ref, "IMEP_ref": imep_ref})
            self.ctrl.do_step(t, PERIOD)
            out = self.ctrl.get(CTRL_OUT)
            self.u = {"SOI": out["SOI"], "FQ": out["FQ"]}
            rows.append([float(v) for v in (*y.values(), *out.values())])
        return np.array(rows)

    def save(self):
        return self.plant.slave.getFMUstate(), self.ctrl.slave.getFMUstate(), dict(self.u)

    def restore(self, saved):
        self.plant.slave.setFMUstate(saved[0])
        self.ctrl.slave.setFMUstate(saved[1])
        self.u = dict(saved[2])

    def close(self):
        self.plant.close()
        self.ctrl.close()


@pytest.fixture(scope="module")
def fmus(built):
    return {name: built(name) for name in ("RCCIEngine", "PSSC", "DSMC")}


def test_state_capabilities_are_declared(fmus):
    for path in fmus.values():
        cs = read_model_description(str(path)).coSimulation
        assert cs.canGetAndSetFMUstate and cs.canSerializeFMUstate


@pytest.mark.parametrize("controller,ctrl_par", [
    ("PSSC", {}),
    ("PSSC", {"delay_cycles": 2}),          # pending delayed commands are state too
    ("DSMC", {}),
])
def test_save_20_run_40_restore_rerun_is_bit_identical(fmus, controller, ctrl_par):
    loop = Loop(fmus["RCCIEngine"], fmus[controller], ctrl_par)
    try:
        loop.run(0, 20)
        saved = loop.save()
        first = loop.run(20, 40)
        assert np.std(first[:, 0]) > 0.3  # cyclic variability is on: the RNG matters

        loop.restore(saved)
        again = loop.run(20, 40)
        print(f"\n[{controller} {ctrl_par}] restore: max |deviation| = {np.abs(again - first).max():.3g}")
        assert np.array_equal(again, first)

        # through serialization, into the same instances
        blobs = loop.plant.slave.serializeFMUstate(saved[0]), loop.ctrl.slave.serializeFMUstate(saved[1])
        loop.restore((loop.plant.slave.deSerializeFMUstate(blobs[0]),
                      loop.ctrl.slave.deSerializeFMUstate(blobs[1]), saved[2]))
        serialized = loop.run(20, 40)
        print(f"[{controller} {ctrl_par}] serialized ({len(blobs[0])} + {len(blobs[1])} bytes): "
              f"max |deviation| = {np.abs(serialized - first).max():.3g}")
        assert np.array_equal(serialized, first)
        for log in (loop.plant.log, loop.ctrl.log):
            assert not [line for line in log if line[0] in ("ERROR", "FATAL")], log
        loop.plant.slave.freeFMUstate(saved[0])
        loop.ctrl.slave.freeFMUstate(saved[1])
    finally:
        loop.close()

    # into fresh instances initialized with other parameters: the state brings its own (model rebuilt)
    fresh = Loop(fmus["RCCIEngine"], fmus[controller], {"N": 3, "delay_cycles": 3}, plant_par={"seed": 5})
    try:
        fresh.restore((fresh.plant.slave.deSerializeFMUstate(blobs[0]),
                       fresh.ctrl.slave.deSerializeFMUstate(blobs[1]), saved[2]))
        elsewhere = fresh.run(20, 40)
        print(f"[{controller} {ctrl_par}] fresh instances: max |deviation| = {np.abs(elsewhere - first).max():.3g}")
        assert np.array_equal(elsewhere, first)
    finally:
        fresh.close()


def test_plant_state_inside_a_cycle_keeps_the_latched_inputs(fmus):
    """1 ms-like sub-cycle steps (4 per cycle): a state saved mid-cycle restores the inputs latched at
    the cycle's start, even if the inputs changed since."""
    h = PERIOD / 4
    plant = FMUInstance(fmus["RCCIEngine"], "plant")
    try:
        plant.initialize(0.0, PLANT_PAR)

        def run(j0, j1, soi):
            rows = []
            for j in range(j0, j1):
                plant.set({"SOI": soi(j), "FQ": 19.0})
                plant.do_step(j * h, h)
                rows.append([float(v) for v in plant.get(PLANT_OUT).values()])
            return np.array(rows)

        run(0, 82, lambda j: 40.0)             # 20.5 cycles: mid-cycle
        saved = plant.slave.getFMUstate()
        first = run(82, 160, lambda j: 40.0 + (j % 7))
        plant.slave.setFMUstate(saved)
        again = run(82, 160, lambda j: 40.0 + (j % 7))
        assert first[-1][PLANT_OUT.index("cycle")] == 40
        assert np.array_equal(again, first)
    finally:
        plant.close()


@pytest.mark.parametrize("how", ["corrupt bytes", "state of another FMU"])
def test_an_unusable_state_is_reported_and_every_later_step_discards(fmus, how):
    """No exception reaches pythonfmu: fmi2SetFMUstate returns OK with a logged error, then fmi2DoStep
    returns fmi2Discard naming the reason (the instance may be partly restored).

    One instance at a time: fmpy's logger proxy (fmpy.logging.addLoggerProxy) keeps ONE logger per
    process, so with several instances alive every FMU's messages reach the last one's callback."""
    with FMUInstance(fmus["RCCIEngine"], "donor") as donor:
        donor.initialize(0.0)
        good = donor.slave.serializeFMUstate(donor.slave.getFMUstate())
    blob = None
    if how == "state of another FMU":
        with FMUInstance(fmus["PSSC"], "controller") as ctrl:
            ctrl.initialize(0.0)
            blob = ctrl.slave.serializeFMUstate(ctrl.slave.getFMUstate())
    with FMUInstance(fmus["RCCIEngine"], "plant") as plant:
        plant.initialize(0.0)
        plant.do_step(0.0, PERIOD)
        if blob is None:
            blob = plant.slave.serializeFMUstate(plant.slave.getFMUstate())
            blob = blob[: len(blob) // 2]
        plant.slave.setFMUstate(plant.slave.deSerializeFMUstate(blob))
        assert any(label == "ERROR" and "fmi2SetFMUstate failed" in text for label, text in plant.log), plant.log
        for k in (1, 2):
            with pytest.raises(FMUError, match="DISCARD") as info:
                plant.do_step(k * PERIOD, PERIOD)
            assert "fmi2SetFMUstate failed" in str(info.value)
        # a good state heals the instance
        plant.slave.setFMUstate(plant.slave.deSerializeFMUstate(good))
        plant.do_step(0.0, PERIOD)
        assert plant.get(["cycle"])["cycle"] == 1
