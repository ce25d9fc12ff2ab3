"""Open-loop run of an engine FMU: an input schedule, one doStep per cycle.

FMI only, through the connection map like a closed-loop run (names and
units of :class:`cosim.loop.plan.SidePlan`): the operating point is read from
the FMU's start values of SOI and FQ, the cycle length from its N_e
parameter (120/N_e s), and the plant is checked against the plant contract
first (:func:`plant_side`).
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping, Optional, Sequence, Tuple

from cosim.fmi import heartbeat
from cosim.loop.results import ResultWriter
from cosim.runtime.tasks import task

INPUTS = ("SOI", "FQ")
#: the plant outputs recorded, those the plant has (CA50 and IMEP it must have)
PLANT_OUTPUTS = ("CA50", "IMEP", "T_soc", "P_soc", "SOC", "misfire", "cycle")

#: demo schedule: (cycles, SOI offset [CAD], FQ offset [mg]) from the operating point
DEMO_SCHEDULE: Tuple[Tuple[int, float, float], ...] = ((20, 0.0, 0.0), (30, 0.0, 3.0), (30, 10.0, 0.0), (20, 0.0, 0.0))


def plant_side(plant_path, links=None, parameters: Optional[Mapping[str, object]] = None):
    """(the plant's :class:`cosim.loop.plan.SidePlan`, its typed parameters, one cycle [s]), after the
    plant contract check (:func:`cosim.loop.plan.require_side`: InterfaceError/FMUError, exit 2)."""
    from cosim.loop.plan import plant_engine_speed, require_side, SidePlan

    side = SidePlan("plant", plant_path, links)
    params = side.parameters(dict(parameters or {}))
    h = 120.0 / plant_engine_speed(side, params, None)
    require_side(side, h)
    return side, params, h


@task("openloop")
def run_openloop(plant_path, csv_path, schedule: Sequence[Tuple[int, float, float]] = DEMO_SCHEDULE,
                 parameters: Optional[Mapping[str, object]] = None, map_file=None) -> Path:
    """Run the schedule (offsets from the FMU's operating point, contract units); write a CSV of the
    inputs and the :data:`PLANT_OUTPUTS` the plant has. ``map_file``: a connection map whose ``[plant]``
    table names the plant's variables."""
    from cosim.loop.master import _Side
    from cosim.loop.scenario import load_map

    links = load_map(map_file).get("plant", {}) if map_file else None
    side, params, h = plant_side(plant_path, links, parameters)
    u0 = [side.contract_value(n, side.start(n)) for n in INPUTS]
    if None in u0:
        raise ValueError(f"the plant FMU gives no start value for {INPUTS[u0.index(None)]}")
    names = [n for n in PLANT_OUTPUTS if side.has(n)]
    plant = _Side(side)
    try:
        write, read = plant.writer(INPUTS), plant.reader(names)
        write(u0)
        plant.initialize(0.0, params)
        step = plant.fmu.stepper()
        with ResultWriter(csv_path, list(INPUTS) + names) as out:
            k, beat = 0, heartbeat.current
            for n_cycles, d_soi, d_fq in schedule:
                inputs = [u0[0] + d_soi, u0[1] + d_fq]
                for _ in range(n_cycles):
                    beat.cycle = k + 1
                    write(inputs)
                    step(k * h, h)
                    k += 1
                    out.write(k * h, dict(zip(list(INPUTS) + names, inputs + list(read()))))
                    beat.done = k
    finally:
        plant.fmu.close()
    return Path(csv_path)
