"""Co-simulation master: one engine (plant) FMU in closed loop with one controller FMU.

The master knows FMI only (through :class:`cosim.fmu_io.FMUInstance`); any
plant and controller that fulfil the interface contracts of
:mod:`cosim.contract`, possibly through a connection map
(:func:`cosim.scenario.load_map`), can be combined.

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
row by row by :class:`cosim.results.ResultWriter`, readable by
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
tools, step order and delay, parameters, seed, bounds, package versions and
whether the run completed (it is written before the first step and updated at
the end, also after a failure).

Errors
------
An FMU returning discard, error or fatal (a pythonfmu FMU whose Python raises
returns fatal) stops the run with :class:`CosimError`, whose message names the
FMU, the FMI call, the cycle and the FMU's last log lines; the rows computed
so far stay in the CSV. Map or parameter names an FMU lacks raise
:class:`cosim.fmu_io.FMUError` before the run, listing the FMU's variables.
"""
from __future__ import annotations

import hashlib
import json
import platform
import sys
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Dict, List, Mapping, Optional, Sequence

from cosim.fmu_io import FMUError, FMUInstance, convert_value
from cosim.results import ResultWriter, _literal
from cosim.scenario import ConnectionMap, Link, Scenario, controller_values, engine_speed, merge

ORDERS = ("gauss-seidel", "jacobi")
#: loop delay in cycles from a measurement to the first command that uses it being applied
DELAY = {"gauss-seidel": 1, "jacobi": 2}

PLANT_INPUTS = ("SOI", "FQ")
PLANT_OUTPUTS = ("CA50", "IMEP")
PLANT_OPTIONAL = ("T_soc", "P_soc", "SOC")
CTRL_INPUTS = ("CA50", "IMEP", "CA50_ref", "IMEP_ref")
CTRL_OUTPUTS = ("SOI", "FQ")
CTRL_OPTIONAL = ("CA50_adm", "IMEP_adm", "T_soc_est", "P_soc_est")
BOUND_NAMES = ("SOI_min", "SOI_max", "FQ_min", "FQ_max", "CA50_min", "CA50_max", "IMEP_min", "IMEP_max")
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

    @property
    def ok(self) -> bool:
        return self.error is None and self.cycles_done == self.cycles


class _Rows(ResultWriter):
    """ResultWriter with a sequence fast path (columns in order, no dict per row)."""

    def write_seq(self, time_: float, values: Sequence[object]) -> None:
        self._file.write(",".join([_literal(time_)] + [_literal(v) for v in values]) + "\n")
        self._file.flush()


class Progress:
    """A one-line progress bar on a terminal, shown once a run takes longer than ``after`` s."""

    def __init__(self, total: int, label: str = "", stream=None, after: float = 2.0, enabled: Optional[bool] = None):
        self.total, self.label = max(1, total), label
        self.stream = stream if stream is not None else sys.stdout
        self.enabled = (hasattr(self.stream, "isatty") and self.stream.isatty()) if enabled is None else enabled
        self.start = time.perf_counter()
        self.after, self._next, self.shown = after, 0.0, False

    def update(self, k: int) -> None:
        if not self.enabled:
            return
        now = time.perf_counter() - self.start
        if now < self.after or now < self._next:
            return
        self._next = now + 0.1
        frac = k / self.total
        bar = "#" * int(30 * frac)
        rate = k / now if now > 0 else 0.0
        self.stream.write(f"\r{self.label} [{bar:<30}] {k}/{self.total} cycles, {rate:,.0f}/s")
        self.stream.flush()
        self.shown = True

    def close(self) -> None:
        if self.shown:
            self.stream.write("\n")
            self.stream.flush()


def sha256(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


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
    """One FMU with its connection-map links (contract name -> FMU variable)."""

    def __init__(self, role: str, path, links: Mapping[str, Link]):
        self.role, self.path = role, Path(path)
        self.links = dict(links or {})
        self.fmu = FMUInstance(self.path, role)
        md = self.fmu.description
        missing = sorted({link.name for link in self.links.values()} - set(self.fmu.variables))
        if missing:
            self.fmu.close()
            raise FMUError(f"{role} FMU {self.path}: the connection map names variable(s) {', '.join(missing)} "
                           f"it does not have; its variables: {', '.join(sorted(self.fmu.variables))}")
        self.model_name = md.modelName

    def link(self, name: str) -> Link:
        return self.links.get(name, Link(name))

    def has(self, name: str) -> bool:
        return self.link(name).name in self.fmu.variables

    def require(self, names: Sequence[str], causality: str) -> None:
        for name in names:
            link = self.link(name)
            v = self.fmu.variables.get(link.name)
            if v is None:
                via = f" (mapped to {link.name!r})" if link.name != name else ""
                raise FMUError(f"{self.role} FMU {self.path}: has no {causality} {name!r}{via}; its variables: "
                               f"{', '.join(sorted(self.fmu.variables))} (use a connection map, --map)")
            if v.causality != causality:
                raise FMUError(f"{self.role} FMU {self.path}: {link.name!r} has causality {v.causality!r}, "
                               f"the master needs an {causality} for {name!r}")

    def parameters(self, values: Mapping[str, object], strict: bool = True) -> Dict[str, object]:
        """Contract/FMU names -> FMU names with converted values; unknown names raise (or are dropped)."""
        out: Dict[str, object] = {}
        for name, value in values.items():
            link = self.link(name)
            v = self.fmu.variables.get(link.name)
            if v is None:
                if strict:
                    self.fmu.variable(link.name)  # raises, listing the FMU's variables
                continue
            if v.causality not in ("parameter", "input"):
                raise FMUError(f"{self.role} FMU {self.path}: {link.name!r} is an {v.causality}, not a parameter")
            if not link.identity:
                try:
                    value = link.to_fmu(value)
                except (TypeError, ValueError):
                    raise FMUError(f"{self.role}: {name} = {value!r}: a mapped parameter needs a number") from None
            kind = "Integer" if v.type == "Enumeration" else v.type
            out[link.name] = convert_value(kind, value, link.name, f"{self.role} FMU {self.path.name}")
        return out

    def start(self, name: str):
        v = self.fmu.variables.get(self.link(name).name)
        return None if v is None or v.start is None else v.start

    def reader(self, names: Sequence[str]):
        """Read contract names (values in contract units)."""
        links = [self.link(n) for n in names]
        raw = self.fmu.reader([link.name for link in links])
        if all(link.identity for link in links):
            return raw
        conv = [link.to_contract for link in links]
        return lambda: [f(v) for f, v in zip(conv, raw())]

    def writer(self, names: Sequence[str]):
        """Write contract names (values in contract units)."""
        links = [self.link(n) for n in names]
        raw = self.fmu.writer([link.name for link in links])
        if all(link.identity for link in links):
            return raw
        conv = [link.to_fmu for link in links]
        return lambda values: raw([f(v) for f, v in zip(conv, values)])

    def describe(self) -> dict:
        md = self.fmu.description
        return {"path": str(self.path), "sha256": sha256(self.path), "guid": md.guid, "modelName": md.modelName,
                "generationTool": md.generationTool, "fmiVersion": md.fmiVersion,
                "map": {k: {"name": v.name, "scale": v.scale, "offset": v.offset} for k, v in self.links.items()}}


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
        progress: Optional[bool] = None) -> RunResult:
    """Co-simulate ``scenario``; write CSV, timing CSV and metadata into ``out_dir``.

    Returns the :class:`RunResult`; raises :class:`CosimError` (with ``.result``)
    if an FMU fails while stepping, :class:`FMUError`/``ValueError`` for unusable input.
    """
    order = order or scenario.order or "gauss-seidel"
    if order not in ORDERS:
        raise ValueError(f"step order {order!r}: use one of {', '.join(ORDERS)}")
    n_cycles = int(cycles if cycles is not None else scenario.cycles)
    if n_cycles < 1:
        raise ValueError(f"cycles = {n_cycles}: must be >= 1")
    cmap = cmap or {}
    overrides = overrides or {}
    started = time.perf_counter()

    plant = ctrl = side = None
    try:
        plant = _Side("plant", plant_path, cmap.get("plant", {}))
        ctrl = _Side("controller", controller_path, cmap.get("controller", {}))
        plant.require(PLANT_INPUTS, "input")
        plant.require(PLANT_OUTPUTS, "output")
        ctrl.require(CTRL_INPUTS, "input")
        ctrl.require(CTRL_OUTPUTS, "output")

        # -- parameters: operating (if present) < seed < scenario section < --set
        seed = {"seed": scenario.seed} if scenario.seed is not None else {}
        ignored = sorted(n for n in merge(scenario.operating, seed) if not plant.has(n))
        p_params = merge(plant.parameters(merge(scenario.operating, seed), strict=False),
                         plant.parameters(scenario.plant), plant.parameters(overrides.get("plant", {})))
        n_e_link = plant.link("N_e")
        given = p_params.get(n_e_link.name)
        start = plant.start("N_e") if plant.has("N_e") else None
        n_e = engine_speed(None if given is None else n_e_link.to_contract(float(given)),
                           None if start is None else n_e_link.to_contract(float(start)), scenario)
        h = 120.0 / n_e
        c_values = controller_values(scenario, overrides, ctrl.has("N_e"), n_e,
                                     controller_has_delay=ctrl.has("delay_cycles"), loop_delay=DELAY[order])
        c_params = merge(ctrl.parameters(c_values), ctrl.parameters(overrides.get("controller", {})))

        # -- columns
        p_opt = [n for n in PLANT_OPTIONAL if plant.has(n)]
        has_misfire = plant.has("misfire")
        c_opt = [n for n in CTRL_OPTIONAL if ctrl.has(n)]
        has_status, has_solve = ctrl.has("status"), ctrl.has("solve_time")
        adm = [n for n in ("CA50_adm", "IMEP_adm") if n in c_opt]
        est = [n for n in c_opt if n not in adm]
        columns = (["cycle", "CA50_ref", "IMEP_ref"] + adm + ["CA50", "IMEP", "SOI", "FQ"] + est + p_opt
                   + (["status"] if has_status else []) + (["misfire"] if has_misfire else []))
        out_dir = Path(out_dir)
        stem = stem or ctrl.model_name
        result = RunResult(csv=out_dir / f"{stem}.csv", meta=out_dir / f"{stem}.json",
                           timing=out_dir / f"{stem}_timing.csv" if has_solve else None, cycles=n_cycles,
                           columns=columns, scenario=scenario.name, controller=ctrl.model_name,
                           plant=plant.model_name, order=order)

        # -- initialization: controller first, the plant starts at the controller's initial command
        side, k = ctrl, 0
        _initialize(ctrl, t0, c_params)
        c_names = list(CTRL_OUTPUTS) + adm + est + (["status"] if has_status else []) + \
            (["solve_time"] if has_solve else [])
        c_read = ctrl.reader(c_names)
        c = c_read()
        bound_names = [n for n in BOUND_NAMES if ctrl.has(n)]
        result.bounds = dict(zip(bound_names, (float(v) for v in ctrl.reader(bound_names)()))) if bound_names else {}
        side = plant
        init_inputs = plant.parameters(dict(zip(PLANT_INPUTS, c[:2])))
        _initialize(plant, t0, merge(p_params, init_inputs))
        p_names = list(PLANT_OUTPUTS) + p_opt + (["misfire"] if has_misfire else [])
        p_read = plant.reader(p_names)
        y = p_read()

        meta = {
            "scenario": {"name": scenario.name, "path": str(scenario.path) if scenario.path else None,
                         "sha256": sha256(scenario.path) if scenario.path else None,
                         "description": scenario.description, "targets": scenario.targets},
            "order": order, "loop_delay_cycles": DELAY[order], "t0": t0, "h": h, "N_e": n_e,
            "cycles": n_cycles, "cycles_done": 0, "completed": False, "error": None, "seed": scenario.seed,
            "fmus": {"plant": plant.describe(), "controller": ctrl.describe()},
            "parameters": {"plant": {k_: _jsonable(v) for k_, v in p_params.items()},
                           "controller": {k_: _jsonable(v) for k_, v in c_params.items()}},
            "operating_not_applied": ignored,
            "initial": {"plant_inputs": dict(zip(PLANT_INPUTS, c[:2])), "plant_outputs": dict(zip(p_names, y))},
            "bounds": result.bounds, "columns": ["time"] + columns,
            "files": {"csv": result.csv.name, "timing": result.timing.name if result.timing else None},
            "versions": package_versions(), "platform": platform.platform(),
            "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        }
        _write_meta(result.meta, meta)

        # -- the loop (pre-resolved value references, no per-cycle dicts)
        targets = scenario.target_table(n_cycles)
        r_ca, r_im = targets["CA50"], targets["IMEP"]
        p_write = plant.writer(PLANT_INPUTS)
        c_write = ctrl.writer(CTRL_INPUTS)
        p_step, c_step = plant.fmu.stepper(), ctrl.fmu.stepper()
        n_adm, n_est, n_popt = len(adm), len(est), len(p_opt)
        i_est = 2 + n_adm
        i_status = i_est + n_est
        i_solve = i_status + (1 if has_status else 0)
        bar = Progress(n_cycles, f"{scenario.name}/{ctrl.model_name}", enabled=progress)
        jacobi = order == "jacobi"
        rows = _Rows(result.csv, columns)
        timing = _Rows(result.timing, ["cycle", "solve_time"]) if has_solve else None
        loop_start = time.perf_counter()
        try:
            for k in range(1, n_cycles + 1):
                t = t0 + (k - 1) * h
                if jacobi:
                    side = plant
                    p_write(c[:2])
                    side = ctrl
                    c_write((y[0], y[1], r_ca[k], r_im[k]))
                    side = plant
                    p_step(t, h)
                    side = ctrl
                    c_step(t, h)
                    side = plant
                    y = p_read()
                else:
                    side = plant
                    p_write(c[:2])
                    p_step(t, h)
                    y = p_read()
                    side = ctrl
                    c_write((y[0], y[1], r_ca[k], r_im[k]))
                    c_step(t, h)
                tk = t0 + k * h
                row = [k, r_ca[k - 1], r_im[k - 1]]
                row += c[2:i_est]
                row += y[:2]
                row += c[:2]
                row += c[i_est:i_status]
                row += y[2:2 + n_popt]
                if has_status:
                    row.append(int(c[i_status]))
                if has_misfire:
                    row.append(bool(y[-1]))
                rows.write_seq(tk, row)
                result.cycles_done = k
                side = ctrl
                c = c_read()
                if timing is not None:  # the controller step at the end of cycle k
                    timing.write_seq(tk, (k, c[i_solve]))
                bar.update(k)
        except FMUError as exc:  # carries the failing FMU's own log lines (cosim.fmu_io)
            result.error = _message(exc, side, result.cycles_done + 1)
            fail_status = getattr(exc, "status", None) or 3
        finally:
            result.loop_seconds = time.perf_counter() - loop_start
            bar.close()
            rows.close()
            if timing is not None:
                timing.close()
            result.seconds = time.perf_counter() - started
            meta.update(cycles_done=result.cycles_done, completed=result.error is None, error=result.error,
                        seconds=round(result.seconds, 3))
            _write_meta(result.meta, meta)
        if result.error is not None:
            raise CosimError(result.error + f"; results up to cycle {result.cycles_done} kept in {result.csv}",
                             result, fail_status)
        return result
    except CosimError:
        raise
    except FMUError as exc:
        if getattr(exc, "status", None) is not None and side is not None:  # a failing FMI call
            raise CosimError(_message(exc, side, 0), None, exc.status) from None
        raise
    finally:
        for s in (plant, ctrl):
            if s is not None:
                s.fmu.close()


def _initialize(side: "_Side", t0: float, parameters) -> None:
    """Initialize one FMU; an error it logs while doing so stops the run before it
    starts, as unusable input (our FMUs report invalid parameters that way)."""
    mark = len(side.fmu.log)
    side.fmu.initialize(t0, parameters)
    errors = [text.strip() for label, text in side.fmu.log[mark:] if label in ("ERROR", "FATAL")]
    if errors:
        raise FMUError(f"{side.role} FMU {side.path.name}: initialization failed: {errors[-1]}")


def _jsonable(v):
    return v if isinstance(v, (bool, int, float, str)) or v is None else str(v)


def _write_meta(path: Path, meta: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(meta, indent=2, sort_keys=False) + "\n", encoding="utf-8")
    tmp.replace(path)
