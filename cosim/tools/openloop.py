"""Open-loop run of an engine FMU: an input schedule, one doStep per cycle.

FMI only: the operating point is read from the FMU's start values of SOI
and FQ, the cycle length from its N_e parameter (120/N_e s).
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping, Optional, Sequence, Tuple

from cosim.fmi import heartbeat
from cosim.fmi.fmu_io import FMUInstance
from cosim.loop.results import ResultWriter
from cosim.loop.scenario import engine_speed
from cosim.runtime.tasks import task

PLANT_OUTPUTS = ("CA50", "IMEP", "T_soc", "P_soc", "SOC", "misfire", "cycle")

#: demo schedule: (cycles, SOI offset [CAD], FQ offset [mg]) from the operating point
DEMO_SCHEDULE: Tuple[Tuple[int, float, float], ...] = ((20, 0.0, 0.0), (30, 0.0, 3.0), (30, 10.0, 0.0), (20, 0.0, 0.0))


def start_value(fmu: FMUInstance, name: str) -> float:
    return float(fmu.variable(name).start)


def cycle_period(fmu: FMUInstance, parameters: Mapping[str, object]) -> float:
    """Engine-cycle length [s] = 120 / N_e: the N_e given, else the FMU's start value
    (the master's rule, :func:`cosim.loop.scenario.engine_speed`; ValueError unless N_e > 0)."""
    start = fmu.variables["N_e"].start if "N_e" in fmu.variables else None
    return 120.0 / engine_speed(parameters.get("N_e"), start)


@task("openloop")
def run_openloop(plant_path, csv_path, schedule: Sequence[Tuple[int, float, float]] = DEMO_SCHEDULE,
                 parameters: Optional[Mapping[str, object]] = None) -> Path:
    """Run the schedule (offsets from the FMU's operating point); write a CSV."""
    parameters = dict(parameters or {})
    with FMUInstance(plant_path, "plant") as plant:
        soi0, fq0 = start_value(plant, "SOI"), start_value(plant, "FQ")
        h = cycle_period(plant, parameters)
        plant.initialize(0.0, parameters)
        columns = ["SOI", "FQ"] + list(PLANT_OUTPUTS)
        with ResultWriter(csv_path, columns) as out:
            k, beat = 0, heartbeat.current
            for n_cycles, d_soi, d_fq in schedule:
                inputs = {"SOI": soi0 + d_soi, "FQ": fq0 + d_fq}
                for _ in range(n_cycles):
                    beat.cycle = k + 1
                    plant.set(inputs)
                    plant.do_step(k * h, h)
                    k += 1
                    out.write(k * h, {**inputs, **plant.get(PLANT_OUTPUTS)})
                    beat.done = k
    return Path(csv_path)
