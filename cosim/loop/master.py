"""Co-simulation master: one engine (plant) FMU in closed loop with one controller FMU.

:func:`execute` runs a :class:`cosim.loop.plan.RunPlan`, which :func:`cosim.loop.plan.make_plan`
resolved once from the scenario, the map and the overrides; :func:`run` does both.
The stages of a run (:class:`_Run`): open the FMUs, initialize them, write the
metadata, step the cycles, complete the metadata.

The master knows FMI only (through :class:`cosim.fmi.fmu_io.FMUInstance`); any
plant and controller that fulfil the interface contracts of
:mod:`cosim.loop.contract`, possibly through a connection map
(:func:`cosim.loop.scenario.load_map`), can be combined.

Time
----
One communication step is one engine cycle: ``h = 120 / N_e`` s, with ``N_e``
the plant's parameter (scenario ``[operating]``/``[plant]``, ``--set``, or the
FMU's start value; 1000 rpm if the plant has none). Step ``k`` (cycle ``k``,
1-based) covers ``[t_(k-1), t_k]`` with ``t_k = t0 + k h`` computed, never
accumulated.

Step orders and loop delay
--------------------------
``gauss-seidel`` (default)
    Master step ``k``: the plant steps cycle ``k`` with the command ``u(k)``;
    then the controller reads the fresh measurement ``y(k)`` and the target of
    cycle ``k+1`` and steps, producing ``u(k+1)``. The command applied in
    cycle ``k+1`` depends on ``y(k)``: ONE cycle of loop delay, exactly what the
    controller's linear design model ``x(k+1) = A x(k) + B u(k)`` assumes.
``jacobi``
    Both FMUs step from one snapshot of the outputs taken at ``t_(k-1)`` (as
    fmpy.ssp and most masters do): the plant gets the controller's last
    outputs, the controller gets the plant's outputs of cycle ``k-1``. The
    command applied in cycle ``k+1`` depends on ``y(k-1)``: TWO cycles of loop
    delay, one more than the design model assumes.

In both orders the controller is given the target of the cycle its command
is for (``k+1``), and the plant's initial inputs are the controller's initial
outputs (so both start at one operating point).

Results (one row per cycle ``k``, time ``t_k``)
----------------------------------------------
``<out>/<controller model>.csv`` (FMI cross-check CSV, streamed and flushed
row by row by :class:`cosim.loop.results.ResultWriter`, readable by
``fmpy.util.read_csv``): ``cycle``, the targets ``CA50_ref``, ``IMEP_ref`` of
cycle k, the controller's outputs that decided cycle k (admissible reference
``CA50_adm``, ``IMEP_adm``; estimates ``T_soc_est``, ``P_soc_est``;
``status``), the measured ``CA50``, ``IMEP`` of cycle k, the inputs ``SOI``,
``FQ`` applied in cycle k, the plant's ``T_soc``, ``P_soc``, ``SOC`` and
``misfire`` (optional outputs are written when the FMUs have them). The
wall-clock ``solve_time`` of the controller step at the end of cycle ``k``
(the one that decides ``u(k+1)``) goes to ``<controller>_timing.csv`` (time,
cycle, solve_time) so that the same scenario and seed give a byte-identical main
CSV. ``<controller>.json`` records FMU paths and SHA-256, GUIDs, generation
tools, FMI versions, each unit conversion (``fmus.<role>.unit_conversions``)
and how the binary runs here (``fmus.<role>.binary``, e.g. compiled from
sources), the variant the tools chose (``fmus.controller.variant``, our native
controller built with other design parameters), step order and delay, the parameters set
(``parameters.<role>``) and those the FMU fixed at build (``parameters.<role>_fixed``: the start values of
its local constants that stand for contract parameter ports), scenario keys not applied, seed,
bounds, package versions and whether the run completed (it is written before the first step and updated at
the end, also after a failure).
:attr:`RunResult.metrics` holds the :mod:`cosim.loop.metrics` of the rows, computed
while they are written (:class:`cosim.loop.metrics.MetricsStream`), so that nothing
is read back and the memory of a run does not grow with its length.

Errors
------
An FMU returning discard, error or fatal (a pythonfmu FMU whose Python raises
returns fatal) stops the run with :class:`CosimError`, whose message names the
FMU, the FMI call, the cycle and the FMU's last log lines; the rows computed
so far stay in the CSV. Map or parameter names an FMU lacks raise
:class:`cosim.fmi.fmu_io.FMUError` before the run, listing the FMU's variables.
"""
from __future__ import annotations

import json
import math
import platform
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from operator import itemgetter
from pathlib import Path
from typing import Dict, List, Mapping, Optional, Sequence

from cosim.fmi import heartbeat
from cosim.fmi.fmu_io import FMUError, FMUInstance, sha256
from cosim.loop.metrics import MetricsStream
from cosim.loop.plan import DELAY, ORDERS, PLANT_INPUTS, CTRL_INPUTS, RunPlan, SidePlan, make_plan
from cosim.loop.progress import Progress
from cosim.loop.results import ResultWriter
from cosim.loop.scenario import ConnectionMap, Scenario, merge

__all__ = ["run", "execute", "CosimError", "RunResult", "DELAY", "ORDERS", "package_versions"]

VERSION_PACKAGES = ("rcci-cosim", "fmpy", "pythonfmu", "numpy", "scipy", "qpsolvers", "daqp", "clarabel", "matplotlib")


class CosimError(FMUError):
    """A failing FMU call; ``result`` holds what was written (None if the run had not started)."""

    def __init__(self, message: str, result: Optional["RunResult"], status: int = 3):
        super().__init__(message)
        self.result = result
        self.status = status


@dataclass
class RunResult:
    csv: Path
    meta: Path
    timing: Optional[Path]
    cycles: int  # cycles requested
    cycles_done: int = 0
    error: Optional[str] = None
    columns: List[str] = field(default_factory=list)
    bounds: Dict[str, float] = field(default_factory=dict)
    scenario: str = ""
    controller: str = ""
    plant: str = ""
    order: str = "gauss-seidel"
    seconds: float = 0.0  # whole run, including instantiation and initialization
    loop_seconds: float = 0.0  # the cycle loop only
    loop_cpu_seconds: float = 0.0  # the cycle loop's CPU time (time.process_time: this process, all its threads)
    metrics: Optional[dict] = None  # cosim.loop.metrics of the rows written, computed while they stream

    @property
    def ok(self) -> bool:
        return self.error is None and self.cycles_done == self.cycles


class _Rows(ResultWriter):
    """ResultWriter for a row whose time is held apart from its values (the timing rows): the values of the
    columns in order, each an ``int`` or a ``float`` (Booleans as 0/1), so that ``repr`` gives
    :func:`cosim.loop.results._literal`'s text."""

    def write_seq(self, time_: float, values: Sequence[object]) -> None:
        self.write_row((time_, *values))


def _row_picker(plan: RunPlan):
    """The CSV row (time, then :attr:`RunPlan.columns`) as a tuple, taken by one ``itemgetter`` from the values a
    cycle gathers: ``[time, cycle, CA50_ref, IMEP_ref, *controller outputs, *plant outputs]``."""
    gathered = ["time", "cycle", "CA50_ref", "IMEP_ref", *plan.controller_outputs, *plan.plant_outputs]
    return itemgetter(*[gathered.index(name) for name in ["time"] + plan.columns])


def _plant_reader(plant: "_Side", plan: RunPlan):
    """The plant's per-cycle reader of :attr:`RunPlan.plant_outputs`; ``misfire`` as 0/1 where a map makes it a
    number other than a Boolean (the row writes it with ``%d``, which gives a Boolean's 0/1)."""
    read = plant.reader(plan.plant_outputs)
    if not plan.has_misfire or plant.plan.link("misfire").identity:
        return read

    def read_misfire_as_bit():
        y = read()
        y[-1] = 1 if y[-1] else 0
        return y

    return read_misfire_as_bit


def package_versions() -> Dict[str, Optional[str]]:
    from importlib import metadata

    out: Dict[str, Optional[str]] = {"python": platform.python_version()}
    for name in VERSION_PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


class _Side:
    """One instantiated FMU of a plan: reads and writes contract names in contract units."""

    def __init__(self, plan: SidePlan):
        self.plan, self.role, self.path, self.model_name = plan, plan.role, plan.path, plan.model_name
        self.fmu = FMUInstance(self.path, self.role)

    def reader(self, names: Sequence[str]):
        links = [self.plan.link(n) for n in names]
        raw = self.fmu.reader([link.name for link in links])
        if all(link.identity for link in links):
            return raw
        conv = [link.to_contract for link in links]
        return lambda: [f(v) for f, v in zip(conv, raw())]

    def writer(self, names: Sequence[str]):
        links = [self.plan.link(n) for n in names]
        raw = self.fmu.writer([link.name for link in links])
        if all(link.identity for link in links):
            return raw
        conv = [link.to_fmu for link in links]
        return lambda values: raw([f(v) for f, v in zip(conv, values)])

    def initialize(self, t0: float, parameters) -> None:
        """Initialize; an error the FMU logs while doing so stops the run before it starts, as unusable
        input, whether the call then returns OK (our pythonfmu FMUs) or fmi2Error (our native FMUs): both
        report invalid parameters that way. A fatal status stays a failing FMU."""
        mark = len(self.fmu.log)
        try:
            self.fmu.initialize(t0, parameters)
        except FMUError as exc:
            if getattr(exc, "status", None) == 4 or not self._logged_errors(mark):
                raise
        errors = self._logged_errors(mark)
        if errors:
            raise FMUError(f"{self.role} FMU {self.path.name}: initialization failed: {errors[-1]}")

    def _logged_errors(self, mark: int) -> List[str]:
        return [text.strip() for label, text in self.fmu.log[mark:] if label in ("ERROR", "FATAL")]


def _message(exc: Exception, side: _Side, k: int) -> str:
    text = str(exc)
    prefix = f"{side.role}: "
    if text.startswith(prefix):
        text = text[len(prefix):]
    where = "initialization" if k == 0 else f"cycle {k}"
    return f"{side.role} FMU {side.path.name} ({side.model_name}) at {where}: {text}"


def run(plant_path, controller_path, scenario: Scenario, out_dir, *, order: Optional[str] = None,
        cmap: Optional[ConnectionMap] = None, overrides: Optional[Mapping[str, Mapping[str, object]]] = None,
        cycles: Optional[int] = None, t0: float = 0.0, stem: Optional[str] = None,
        progress: Optional[bool] = None, preview: Optional[int] = None) -> RunResult:
    """Co-simulate ``scenario``: :func:`cosim.loop.plan.make_plan`, then :func:`execute`."""
    plan = make_plan(plant_path, controller_path, scenario, order=order, cmap=cmap, overrides=overrides,
                     cycles=cycles, t0=t0, preview=preview)
    return execute(plan, out_dir, stem=stem, progress=progress)


class _Run:
    """The stages of executing one plan: open, initialize, record the metadata, step, finish."""

    def __init__(self, plan: RunPlan, out_dir, stem: Optional[str]):
        self.plan = plan
        self.started = time.perf_counter()
        out_dir = Path(out_dir)
        stem = stem or plan.controller.model_name
        self.result = RunResult(
            csv=out_dir / f"{stem}.csv", meta=out_dir / f"{stem}.json",
            timing=out_dir / f"{stem}_timing.csv" if plan.has_solve_time else None, cycles=plan.cycles,
            columns=plan.columns, scenario=plan.scenario.name, controller=plan.controller.model_name,
            plant=plan.plant.model_name, order=plan.order)
        self.plant: Optional[_Side] = None
        self.ctrl: Optional[_Side] = None
        self.side: Optional[_Side] = None  # the FMU being called (for error messages)
        self.meta: dict = {}
        self.stream: Optional[MetricsStream] = None

    def open(self) -> None:
        heartbeat.current.cycle = 0  # initialization
        self.plant = _Side(self.plan.plant)
        self.ctrl = _Side(self.plan.controller)

    def initialize(self):
        """Controller first; the plant starts at the controller's initial command. Returns (c, y)."""
        plan, ctrl, plant = self.plan, self.ctrl, self.plant
        self.side = ctrl
        ctrl.initialize(plan.t0, plan.controller_parameters)
        c = ctrl.reader(plan.controller_outputs)()
        _require_finite(c, plan.controller_outputs[:2])
        if plan.bounds:
            self.result.bounds = dict(zip(plan.bounds, (float(v) for v in ctrl.reader(plan.bounds)())))
        self.side = plant
        init_inputs = plan.plant.parameters(dict(zip(PLANT_INPUTS, c[:2])))
        plant.initialize(plan.t0, merge(plan.plant_parameters, init_inputs))
        y = plant.reader(plan.plant_outputs)()
        _require_finite(y, plan.plant_outputs[:2])
        return c, y

    def write_metadata(self, c, y) -> None:
        plan, sc = self.plan, self.plan.scenario
        self.meta = {
            "scenario": {"name": sc.name, "path": str(sc.path) if sc.path else None,
                         "sha256": sha256(sc.path) if sc.path else None,
                         "description": sc.description, "targets": sc.targets},
            "order": plan.order, "loop_delay_cycles": plan.loop_delay, "t0": plan.t0, "h": plan.h, "N_e": plan.n_e,
            "cycles": plan.cycles, "cycles_done": 0, "completed": False, "error": None, "signal": None,
            "seed": sc.seed,
            "fmus": {"plant": plan.plant.describe(), "controller": plan.controller.describe()},
            "parameters": {"plant": {k: _jsonable(v) for k, v in plan.plant_parameters.items()},
                           "controller": {k: _jsonable(v) for k, v in plan.controller_parameters.items()},
                           **{f"{role}_fixed": {k: _jsonable(v) for k, v in side.fixed_parameters().items()}
                              for role, side in (("plant", plan.plant), ("controller", plan.controller))}},
            "operating_not_applied": plan.operating_not_applied,
            "scenario_keys_not_applied": plan.not_applied, "warnings": plan.warnings,
            "initial": {"plant_inputs": dict(zip(PLANT_INPUTS, c[:2])),
                        "plant_outputs": dict(zip(plan.plant_outputs, y))},
            "bounds": self.result.bounds, "columns": ["time"] + plan.columns,
            "files": {"csv": self.result.csv.name, "timing": self.result.timing.name if self.result.timing else None},
            "versions": package_versions(), "platform": platform.platform(),
            "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        }
        _write_meta(self.result.meta, self.meta)

    def step(self, c, y, progress: Optional[bool]) -> None:
        """The cycle loop (pre-resolved value references, no per-cycle dicts); rows streamed as they come.

        Per cycle: the FMI calls of :class:`cosim.fmi.fmu_io.FMUInstance`'s readers, writers and steppers
        (bound once), one ``itemgetter`` that takes the row from the values gathered (:func:`_row_picker`),
        one ``%`` that formats it (:attr:`cosim.loop.results.ResultWriter.row_format`) and one write.

        The coupled signals (CA50, IMEP from the plant; SOI, FQ from the
        controller) must be finite: a NaN or inf stops the run as a failing FMU.
        The heartbeat (:mod:`cosim.fmi.heartbeat`) gets the cycle in progress and the
        last cycle written (two stores per cycle); its ``stop`` flag, read once per
        cycle, ends the run between two cycles with KeyboardInterrupt."""
        plan, plant, ctrl, result = self.plan, self.plant, self.ctrl, self.result
        t0, h, n_cycles, n_pv = plan.t0, plan.h, plan.cycles, plan.preview_cycles
        r_ca, r_im = plan.targets["CA50"], plan.targets["IMEP"]
        p_read, c_read = _plant_reader(plant, plan), ctrl.reader(plan.controller_outputs)
        p_write, c_write = plant.writer(PLANT_INPUTS), ctrl.writer(list(CTRL_INPUTS) + plan.preview_inputs)
        p_step, c_step = plant.fmu.stepper(), ctrl.fmu.stepper()
        pick = _row_picker(plan)
        i_solve = plan.controller_outputs.index("solve_time") if plan.has_solve_time else None
        bar = Progress(n_cycles, f"{plan.scenario.name}/{ctrl.model_name}", enabled=progress)
        show = bar.enabled or bar.log
        jacobi = plan.order == "jacobi"
        rows = ResultWriter(result.csv, plan.columns, integers=("cycle", "status", "misfire"), floats=True)
        timing = _Rows(result.timing, ["cycle", "solve_time"], integers=("cycle",), floats=True) \
            if i_solve is not None else None
        self.stream = stream = MetricsStream(["time"] + plan.columns, result.bounds)
        write_row, stream_row = rows.write_row, stream.row
        isfinite, words = math.isfinite, heartbeat.words(heartbeat.current)
        stop, cycle, done = heartbeat.STOP, heartbeat.CYCLE, heartbeat.DONE
        words[cycle] = 1
        loop_start, loop_cpu_start = time.perf_counter(), time.process_time()
        try:
            for k in range(1, n_cycles + 1):
                if words[stop]:
                    raise KeyboardInterrupt
                t = t0 + (k - 1) * h
                self.side = plant
                p_write(c)  # its first two values: SOI, FQ
                if jacobi:  # both from the outputs of cycle k - 1
                    self.side = ctrl
                    c_write([y[0], y[1], r_ca[k], r_im[k], *r_ca[k + 1:k + 1 + n_pv], *r_im[k + 1:k + 1 + n_pv]])
                    self.side = plant
                p_step(t, h)
                if jacobi:
                    self.side = ctrl
                    c_step(t, h)
                    self.side = plant
                y = p_read()
                if not (isfinite(y[0]) and isfinite(y[1])):
                    _require_finite(y, plan.plant_outputs[:2])
                self.side = ctrl
                if not jacobi:
                    c_write([y[0], y[1], r_ca[k], r_im[k], *r_ca[k + 1:k + 1 + n_pv], *r_im[k + 1:k + 1 + n_pv]])
                    c_step(t, h)
                tk = t0 + k * h
                row = pick([tk, k, r_ca[k - 1], r_im[k - 1], *c, *y])
                write_row(row)
                stream_row(row)
                result.cycles_done = words[done] = k
                words[cycle] = k + 1  # the controller's next read is the command of cycle k + 1
                c = c_read()
                if not (isfinite(c[0]) and isfinite(c[1])):
                    _require_finite(c, plan.controller_outputs[:2])
                if timing is not None:  # the controller step at the end of cycle k
                    timing.write_seq(tk, (k, c[i_solve]))
                    stream.solve_time(c[i_solve])
                if show:
                    bar.update(k)
        finally:
            result.loop_seconds = time.perf_counter() - loop_start
            result.loop_cpu_seconds = time.process_time() - loop_cpu_start
            bar.close()
            rows.close()
            if timing is not None:
                timing.close()

    def finish(self) -> None:
        """Complete the metadata (also after a failure)."""
        result = self.result
        result.seconds = time.perf_counter() - self.started
        if result.cycles_done and self.stream is not None:
            result.metrics = self.stream.result(result.csv, self.meta)
        self.meta.update(cycles_done=result.cycles_done, completed=result.ok, error=result.error,
                         seconds=round(result.seconds, 3))
        _write_meta(result.meta, self.meta)

    def close(self) -> None:
        for s in (self.plant, self.ctrl):
            if s is not None:
                s.fmu.close()


def execute(plan: RunPlan, out_dir, *, stem: Optional[str] = None, progress: Optional[bool] = None) -> RunResult:
    """Execute ``plan``; write CSV, timing CSV and metadata into ``out_dir``.

    Returns the :class:`RunResult`; raises :class:`CosimError` (with ``.result``)
    if an FMU fails, :class:`FMUError` for unusable input (e.g. an FMU that logs
    an error while it initializes).
    """
    r = _Run(plan, out_dir, stem)
    try:
        r.open()
        c, y = r.initialize()
        r.write_metadata(c, y)
        try:
            r.step(c, y, progress)
        except FMUError as exc:  # carries the failing FMU's own log lines (cosim.fmi.fmu_io)
            r.result.error = _message(exc, r.side, r.result.cycles_done + 1)
            fail_status = getattr(exc, "status", None) or 3
        finally:
            r.finish()
        if r.result.error is not None:
            raise CosimError(r.result.error + f"; results up to cycle {r.result.cycles_done} kept in {r.result.csv}",
                             r.result, fail_status)
        return r.result
    except CosimError:
        raise
    except FMUError as exc:
        if getattr(exc, "status", None) is not None and r.side is not None:  # a failing FMI call
            raise CosimError(_message(exc, r.side, 0), None, exc.status) from None
        raise
    finally:
        r.close()


def _require_finite(values, names) -> None:
    """FMUError (a failing FMU, exit 1) naming the first of ``names`` whose value is NaN or inf."""
    for name, v in zip(names, values):
        if not math.isfinite(v):
            err = FMUError(f"fmi2GetReal returned a non-finite output {name} = {v!r}")
            err.status = 3
            raise err


def _jsonable(v):
    return v if isinstance(v, (bool, int, float, str)) or v is None else str(v)


def _write_meta(path: Path, meta: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(meta, indent=2, sort_keys=False) + "\n", encoding="utf-8")
    tmp.replace(path)
