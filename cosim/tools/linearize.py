"""Identify the controller's linear design model from an engine FMU (FMI only).

Model (paper Sec. IV, Eq. 1 in deviation variables around a steady operating
point x0 = x_ss(u0)):

    x(k+1) = A x(k) + B u(k),   y(k) = C x(k),
    x = [CA50, T_soc, P_soc, IMEP] - x0,  u = [SOI, FQ] - u0,  y = [CA50, IMEP] - y0

Indexing: x(k) holds the outputs of engine cycle k and u(k) is the input that
is applied in cycle k+1, the cycle that produces x(k+1). A controller that
sees x(k) at the end of cycle k therefore computes u(k) for the next cycle:
one cycle of loop delay, as in a Gauss-Seidel master.

Identification: one plant instance, with variability and noise at their
defaults (off), is first settled at u0. It is then driven by a seeded
multi-level excitation: each input holds a random level in its amplitude band
for 1 to 4 cycles. The recorded cycles are fitted by
:mod:`cosim.tools.identification` (least squares, the last third held out to
measure the one-step and free-run prediction errors). At least
:data:`MIN_CYCLES` excitation cycles are required, so that both parts hold
enough cycles for a fit and a meaningful error; the seed is an integer >= 0.
:func:`write_model` refuses a model with a non-finite number (strict JSON).

Any engine, through FMI only: the plant is read through a connection map
(``links``, contract name -> :class:`cosim.loop.scenario.Link`) with the run
plan's unit conversion (:class:`cosim.loop.plan.SidePlan`), so the model is in
contract units (CAD, kPa, mg) whatever the FMU's names and units. The
operating point is the FMU's start values of SOI and FQ (converted) or the
one given. The model records the plant FMU's path, GUID, SHA-256, FMI
version, the map, the unit conversions and the fit errors.

Engines exposing only CA50 and IMEP (no T_soc, P_soc) get the black-box ARX
model (:func:`cosim.tools.identification.identify_arx`), whose states are
lagged outputs and inputs, not T_soc and P_soc.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Dict, Optional

import numpy as np

from cosim.fmi import heartbeat
from cosim.fmi.fmu_io import sha256
from cosim.fmi.units import describe as describe_conversions
from cosim.runtime.tasks import task
from cosim.tools.identification import INPUTS, OUTPUTS, STATES, UNITS, identify_arx, identify_physical
from fmu_controller.steady_map import MAP_KEY

#: fewest excitation cycles :func:`identify` accepts (two thirds train the 24 coefficients of [A B], a third
#: is held out)
MIN_CYCLES = 100

DEFAULTS = dict(cycles=1500, amplitude_SOI=6.0, amplitude_FQ=2.0, seed=2018, settle_cycles=40, holdout=1 / 3)


def excitation(n: int, u0: np.ndarray, amplitude: np.ndarray, seed: int) -> np.ndarray:
    """Seeded multi-level inputs: each input holds a uniform level 1-4 cycles."""
    rng = np.random.default_rng(seed)
    u = np.empty((n, len(u0)))
    for j in range(len(u0)):
        k = 0
        while k < n:
            hold = int(rng.integers(1, 5))
            u[k:k + hold, j] = u0[j] + amplitude[j] * rng.uniform(-1.0, 1.0)
            k += hold
    return u


def plant_side(plant_path, links=None, strict: bool = False):
    """The plant as the master sees it (names and unit conversions resolved once: :class:`cosim.loop.plan.SidePlan`);
    ``strict``: a variable without a unit (taken in the contract's) is an FMUError, as for ``run --strict``."""
    from cosim.fmi.fmu_io import FMUError
    from cosim.loop.plan import SidePlan

    side = SidePlan("plant", plant_path, links)
    side.require(INPUTS, "input")
    side.require(OUTPUTS, "output")
    for port, message in side.unit_errors.items():
        if port in (*INPUTS, *STATES):
            raise FMUError(message)
    if strict and side.unit_assumptions:
        raise FMUError(f"{side.unit_assumptions[0]} (--strict: declare the unit in the FMU or the map)")
    return side


def default_out(plant_path) -> Path:
    """Where ``linearize`` writes without ``--out``: ``<plant stem>_linear.json`` in the current folder."""
    return Path.cwd() / f"{Path(plant_path).stem}_linear.json"


def physical(side) -> bool:
    """True if the plant exposes T_soc and P_soc (as outputs): the 4-state physical model applies."""
    return all(side.has(n) and side.variables[side.link(n).name].causality == "output" for n in ("T_soc", "P_soc"))


def collect(side, u: np.ndarray, u0: np.ndarray, settle_cycles: int,
            parameters: Optional[Dict[str, object]] = None, names=STATES, warnings: Optional[list] = None):
    """Run the FMU: settle at u0, then apply ``u`` row by row (one row a cycle); contract names and units.

    Returns (``names`` settled at u0, ``names`` per cycle), the rows aligned with ``u``. The FMU's log
    lines of status warning or worse are appended to ``warnings`` if given (an input it clamps, say).
    """
    from cosim.loop.master import _Side
    from cosim.loop.plan import plant_engine_speed

    fmu_params = side.parameters(dict(parameters or {}))
    period = 120.0 / plant_engine_speed(side, fmu_params, None)
    plant = _Side(side)
    try:
        write, read = plant.writer(INPUTS), plant.reader(list(names))
        write(list(u0))
        plant.initialize(0.0, fmu_params)
        step = plant.fmu.stepper()
        k = 0

        def cycle(inputs):
            nonlocal k
            heartbeat.current.cycle = k + 1
            write(list(inputs))
            step(k * period, period)
            k += 1
            return read()

        for _ in range(settle_cycles):
            x_ss = cycle(u0)
        x = np.array([cycle(row) for row in u], dtype=float)
        return np.array(x_ss, dtype=float), x
    finally:
        if warnings is not None:
            warnings.extend(text.strip() for label, text in plant.fmu.log
                            if label not in ("OK", "PENDING") and text.strip() not in warnings)
        plant.fmu.close()



def _is_int(value) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def _check_settings(cycles, seed, settle_cycles, holdout, amplitude_SOI, amplitude_FQ) -> None:
    if not _is_int(cycles) or cycles < MIN_CYCLES:
        raise ValueError(f"cycles = {cycles!r}: need an integer >= {MIN_CYCLES} (a third of the excitation is "
                         f"held out to measure the prediction error; default {DEFAULTS['cycles']})")
    if not _is_int(seed) or seed < 0:
        raise ValueError(f"seed = {seed!r}: need an integer >= 0")
    if not _is_int(settle_cycles) or settle_cycles < 1:
        raise ValueError(f"settle_cycles = {settle_cycles!r}: need an integer >= 1")
    if not (isinstance(holdout, (int, float)) and 0.0 < holdout < 1.0):
        raise ValueError(f"holdout = {holdout!r}: need a fraction strictly between 0 and 1")
    for name, value in (("amplitude_SOI", amplitude_SOI), ("amplitude_FQ", amplitude_FQ)):
        if not (isinstance(value, (int, float)) and not isinstance(value, bool) and np.isfinite(value) and value > 0):
            raise ValueError(f"{name} = {value!r}: need a finite number > 0")


@task("linearize")
def identify(plant_path, u0=None, cycles=DEFAULTS["cycles"], amplitude_SOI=DEFAULTS["amplitude_SOI"],
             amplitude_FQ=DEFAULTS["amplitude_FQ"], seed=DEFAULTS["seed"],
             settle_cycles=DEFAULTS["settle_cycles"], holdout=DEFAULTS["holdout"],
             parameters: Optional[Dict[str, object]] = None, links=None, map_file=None) -> dict:
    """Identify the design model from the FMU; returns the JSON-ready model dictionary.

    ``links``: the plant's connection map (contract name -> Link), or ``map_file``
    a connection map file whose ``[plant]`` table is used (from the CLI, which runs
    this in an isolated worker, :func:`cosim.runtime.isolation.call`). The
    physical 4-state model if the plant has T_soc and P_soc outputs, else
    the black-box ARX model (:func:`identify_arx`). ValueError, before the FMU
    is loaded, for fewer than :data:`MIN_CYCLES` cycles, a seed that is not an
    integer >= 0, fewer than one settle cycle, a hold-out fraction outside
    (0, 1) or an amplitude that is not a number > 0.
    """
    _check_settings(cycles, seed, settle_cycles, holdout, amplitude_SOI, amplitude_FQ)
    from cosim.loop.plan import map_record

    if map_file is not None:
        from cosim.loop.scenario import load_map

        links = load_map(map_file).get("plant", {})
    side = plant_side(plant_path, links)
    if u0 is None:
        u0 = [side.contract_value(n, side.start(n)) for n in INPUTS]
        if None in u0:
            raise ValueError(f"the plant FMU gives no start value for {INPUTS[u0.index(None)]}: give --soi and --fq")
    u0 = np.array(u0, dtype=float)
    amplitude = np.array([amplitude_SOI, amplitude_FQ])
    u = excitation(cycles, u0, amplitude, seed)
    settings = {"cycles": cycles, "settle_cycles": settle_cycles, "seed": seed,
                "amplitude": {"SOI": amplitude_SOI, "FQ": amplitude_FQ}}
    logged: list = []
    if physical(side):
        x0, x = collect(side, u, u0, settle_cycles, parameters, STATES, logged)
        model = identify_physical(x0, x, u0, u, holdout, settings)
    else:
        y0, y = collect(side, u, u0, settle_cycles, parameters, OUTPUTS, logged)
        model = identify_arx(y0, y, u0, u, holdout, settings)
    #: what the plant FMU logged at warning level or worse while it was excited (a clamped input, say)
    model["identification"]["plant_warnings"] = logged
    model[MAP_KEY] = steady_state_map(side, model, u0, amplitude, parameters, seed)
    md = side.description
    model["plant"] = {"model_name": md.modelName, "guid": md.guid, "generation_tool": md.generationTool,
                      "fmi_version": md.fmiVersion, "path": str(side.path), "sha256": sha256(side.path),
                      "parameters": dict(parameters or {}),
                      "map": map_record(side.links), "unit_conversions": describe_conversions(side.conversions),
                      "unit_warnings": side.warnings}
    box = {n: [float(max(0.0, u0[i] - BOX_FACTOR * amplitude[i])) if n == "FQ" else
               float(u0[i] - BOX_FACTOR * amplitude[i]), float(u0[i] + BOX_FACTOR * amplitude[i])]
           for i, n in enumerate(INPUTS)}
    y0 = np.array(model["C"]) @ np.array(model["x0"])
    model["design"] = {
        "input_box": box,
        "output_box": {"CA50": [float(y0[0] - CA50_MARGIN), float(y0[0] + CA50_MARGIN)],
                       "IMEP": [float(IMEP_RANGE[0] * y0[1]), float(IMEP_RANGE[1] * y0[1])]},
        "note": f"bounds of a controller built on this model (rcci-cosim build --model): inputs u0 +- {BOX_FACTOR:g} "
                f"x the excitation amplitude (FQ >= 0), CA50 y0 +- {CA50_MARGIN:g} CAD, IMEP {IMEP_RANGE[0]:g}..."
                f"{IMEP_RANGE[1]:g} x y0 (safety limits that do not bind in normal operation)"}
    return model


#: input box of a controller built on the model: u0 +- BOX_FACTOR x the excitation amplitude
BOX_FACTOR = 3.0
#: its output bounds: CA50 y0 +- CA50_MARGIN [CAD], IMEP IMEP_RANGE x y0 (as wide as our defaults around our y0)
CA50_MARGIN = 20.0
IMEP_RANGE = (0.2, 2.0)


#: steady-state map (:func:`steady_state_map`): grid u0 +- MAP_FACTOR x the amplitude (FQ >= 0), MAP_STEPS
#: intervals per input, each node held MAP_HOLD cycles, the mean of its last MAP_AVERAGE cycles recorded
MAP_FACTOR, MAP_STEPS, MAP_HOLD, MAP_AVERAGE = 3.5, 21, 30, 5
#: ... and its lag weights (:func:`map_lag_weights`): MAP_LAG_CYCLES cycles of random levels over the grid's box
MAP_LAG_CYCLES = 600


def steady_state_map(side, model: dict, u0: np.ndarray, amplitude: np.ndarray, parameters=None, seed=0) -> dict:
    """The plant's steady outputs on an input grid (model key ``steady_state_map``,
    :mod:`fmu_controller.steady_map`): u0 +- MAP_FACTOR x the excitation amplitude (FQ >= 0, a little
    wider than the design box), every node held MAP_HOLD cycles in one run (snake order, so each move
    is one grid step), the mean of the last MAP_AVERAGE cycles recorded, and how much the output still
    moved over those cycles (``settled``: the largest change, per output).  A plant that misfires or
    gives a non-finite output at a node gets no map (``None``, the reason printed): the PSSC+ then runs
    without the feed-forward, as on a model from before the map.  ``model`` (the identified model's
    dictionary) and ``seed`` are for the lag weights (:func:`map_lag_weights`)."""
    low = [u0[i] - MAP_FACTOR * amplitude[i] for i in range(len(INPUTS))]
    low = [max(0.0, v) if n == "FQ" else v for n, v in zip(INPUTS, low)]
    grid = [np.linspace(low[i], u0[i] + MAP_FACTOR * amplitude[i], MAP_STEPS + 1) for i in range(len(INPUTS))]
    nodes = [(i, j) for i in range(len(grid[0]))
             for j in (range(len(grid[1])) if i % 2 == 0 else reversed(range(len(grid[1]))))]
    rows = np.repeat([[grid[0][i], grid[1][j]] for i, j in nodes], MAP_HOLD, axis=0)
    names = list(OUTPUTS) + (["misfire"] if side.has("misfire") else [])
    _, y = collect(side, rows, u0, MAP_HOLD, parameters, names)
    y = y.reshape(len(nodes), MAP_HOLD, len(names))[:, -MAP_AVERAGE:]
    if not np.all(np.isfinite(y)) or ("misfire" in names and np.any(y[..., -1] != 0)):
        print(f"steady-state map: not recorded (the plant misfires or gives non-finite outputs somewhere on "
              f"the grid {INPUTS[0]} {grid[0][0]:g}..{grid[0][-1]:g}, {INPUTS[1]} {grid[1][0]:g}..{grid[1][-1]:g})")
        return None
    values = np.empty((len(grid[0]), len(grid[1]), len(OUTPUTS)))
    for (i, j), block in zip(nodes, y):
        values[i, j] = block[:, :len(OUTPUTS)].mean(axis=0)
    moved = np.abs(np.diff(y[..., :len(OUTPUTS)], axis=1)).max(axis=(0, 1))
    result = {"inputs": list(INPUTS), "outputs": list(OUTPUTS),
              "grid": {n: g.tolist() for n, g in zip(INPUTS, grid)},
              "values": {n: values[..., k].tolist() for k, n in enumerate(OUTPUTS)},
              "method": f"each node held {MAP_HOLD} cycles in one run (snake order), mean of the last "
                        f"{MAP_AVERAGE}; grid u0 +- {MAP_FACTOR:g} x the excitation amplitude, {MAP_STEPS} steps",
              "settled": {n: float(v) for n, v in zip(OUTPUTS, moved)}}
    result.update(map_lag_weights(side, dict(model, **{MAP_KEY: result}), grid, u0, parameters, seed))
    return result


def map_lag_weights(side, model: dict, grid, u0: np.ndarray, parameters=None, seed=0) -> dict:
    """How the model's steady-state error e(u) appears over time (:mod:`fmu_controller.steady_map`, "lag
    weights"): the plant is driven by MAP_LAG_CYCLES cycles of seeded random levels over the map's box
    (each held 1-6 cycles), the linear model is run freely on the same inputs, and its output error
    r(k) is fitted per output as ``(1 - w) e(u(k)) + w e(u(k-1))`` (u(k): the input of the cycle that
    gives y(k); least squares for w, kept in [0, 1], so the weights sum to 1 and the steady state stays
    the map's).  Returns ``{"lag_weights": {output: [1 - w, w]}, "lag_fit": {...}}``."""
    from fmu_controller.linear_model import LinearModel
    from fmu_controller.steady_map import SteadyStateMap

    lm = LinearModel.from_dict(model)
    ssm = SteadyStateMap.from_model(lm)
    rng = np.random.default_rng(seed)
    u = np.empty((MAP_LAG_CYCLES, len(INPUTS)))
    k = 0
    while k < MAP_LAG_CYCLES:
        hold = int(rng.integers(1, 7))
        u[k:k + hold] = [rng.uniform(g[0], g[-1]) for g in grid]
        k += hold
    _, y = collect(side, u, u0, MAP_HOLD, parameters, OUTPUTS)
    if not np.all(np.isfinite(y)):
        print("steady-state map: lag weights not fitted (non-finite outputs): e(u(k)) alone")
        return {"lag_weights": {n: [1.0, 0.0] for n in lm.outputs}}
    x = np.zeros(lm.n)
    lin = np.empty_like(y)
    for j in range(len(u)):
        x = lm.A @ x + lm.B @ (u[j] - lm.u0)
        lin[j] = lm.C @ x + lm.y0
    r = y - lin
    e1 = ssm.error(u)
    e2 = ssm.error(np.vstack([u0, u[:-1]]))
    weights, fit = {}, {}
    for o, name in enumerate(lm.outputs):
        a, b = e2[:, o] - e1[:, o], r[:, o] - e1[:, o]
        w = float(np.clip(a @ b / (a @ a), 0.0, 1.0)) if a @ a > 0 else 0.0
        weights[name] = [1.0 - w, w]
        fit[name] = {"rms_without_map": float(np.sqrt(np.mean(r[:, o] ** 2))),
                     "rms_static": float(np.sqrt(np.mean(b ** 2))),
                     "rms_lagged": float(np.sqrt(np.mean((b - w * a) ** 2)))}
    return {"lag_weights": weights,
            "lag_fit": {"method": f"{MAP_LAG_CYCLES} cycles of seeded random levels over the grid's box, held "
                                  f"1-6 cycles; free-run error of the linear model fitted as (1 - w) e(u(k)) + "
                                  f"w e(u(k-1)), w in [0, 1]", "seed": int(seed), "rms": fit}}


def check_out(path, force: bool = False) -> Path:
    """``path`` if the model may be written there: FileExistsError for an existing file unless ``force``."""
    path = Path(path)
    if path.exists() and not force:
        raise FileExistsError(f"{path} exists: not overwritten (give --force to overwrite it, or --out another file)")
    return path


def write_model(model: dict, path, force: bool = False) -> Path:
    """Write ``model`` as strict JSON; ValueError (nothing written) if it holds NaN or inf, FileExistsError
    if ``path`` exists and not ``force`` (:func:`check_out`)."""
    path = check_out(path, force)
    try:
        text = json.dumps(model, indent=2, allow_nan=False) + "\n"
    except ValueError as exc:
        raise ValueError(f"{path}: not written: the model holds a non-finite number, which strict JSON cannot "
                         f"represent ({exc})") from None
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w" if force else "x") as f:
        f.write(text)
    return path


def _zeros_line(analysis: dict) -> str:
    """The transmission zeros and whether the sliding design (minimum phase) can use the model."""
    zeros = analysis.get("transmission_zeros")
    if zeros is None:
        return "transmission zeros: none defined (CB singular): no PSSC or DSMC can be designed on this model"
    text = ", ".join(f"{re:.3f}{im:+.3f}j" if im else f"{re:.3f}" for re, im in zeros) or "none"
    if analysis["minimum_phase"]:
        return f"transmission zeros: {text} (minimum phase, as the sliding design needs)"
    return (f"transmission zeros: {text}: NOT minimum phase (a zero on or outside the unit circle): no PSSC or "
            "DSMC can be designed on this model (rcci-cosim build --model refuses it)")


def summary(model: dict) -> str:
    a, f = model["analysis"], model["fit"]
    eig = ", ".join(f"{re:.3f}{im:+.3f}j" if im else f"{re:.3f}" for re, im in a["eig_A"])
    p = len(model["outputs"])
    ident = model.get("identification", {})
    lines = []
    if "orders" in ident:
        lines.append(f"black-box ARX model, na = {ident['orders']['na']}, nb = {ident['orders']['nb']} "
                     f"({len(model['states'])} states: {', '.join(model['states'])}); T_soc/P_soc not identified")
    lines += [
        f"eig(A): {eig}  (spectral radius {a['spectral_radius']:.3f})",
        f"rank(CB) = {a['rank_CB']} (relative degree one: {a['rank_CB'] == p}), cond(CB) = {a['cond_CB']:.1f}",
        _zeros_line(a),
        f"observability rank of (A, C) = {a['observability_rank']} of {len(model['states'])}",
        "held-out prediction error (RMSE; free run also as fraction of the signal std):",
    ]
    for n in f["one_step_rmse"]:
        lines.append(f"  {n:6s} one-step {f['one_step_rmse'][n]:9.4g}   free-run {f['free_run_rmse'][n]:9.4g}"
                     f"   ({f['free_run_nrmse'][n]:.3f} of std {f['held_out_std'][n]:.4g}) {UNITS[n]}")
    logged = ident.get("plant_warnings") or []
    if logged:
        lines.append(f"warning: the plant FMU logged {len(logged)} warning(s) while it was excited (the model "
                     f"may not describe the operating point asked for): " + " | ".join(logged[:3])
                     + (" | ..." if len(logged) > 3 else ""))
    ssm = model.get(MAP_KEY)
    if ssm:
        grid = ssm["grid"]
        lines.append(f"steady-state map (PSSC+ steady_map): {' x '.join(str(len(g)) for g in grid.values())} nodes, "
                     + ", ".join(f"{k} {g[0]:g}..{g[-1]:g}" for k, g in grid.items()) + "; lag weights "
                     + ", ".join(f"{k} {w[1]:.2f}" for k, w in ssm.get("lag_weights", {}).items()))
    return "\n".join(lines)
