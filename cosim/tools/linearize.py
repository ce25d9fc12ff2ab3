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
for 1 to 4 cycles. [A B] comes from least squares on states scaled by their
standard deviation. The last third of the data is held out: the one-step and
the free-run prediction errors are computed there. At least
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

Engines exposing only CA50 and IMEP (no T_soc, P_soc) get a black-box model
(:func:`identify_arx`): an ARX model

    y(k+1) = sum_{i=1..na} A_i y(k+1-i) + sum_{j=1..nb} B_j u(k+1-j)

(deviation variables, the indexing above), orders na, nb in 1..3 chosen on
a validation part of the training data (the smallest order whose free-run
error is within :data:`ORDER_TOLERANCE` x, or :data:`ORDER_FLOOR` of, the
best), realised in the
state x(k) = [y(k), ..., y(k-na+1), u(k-1), ..., u(k-nb+1)] with C = [I 0].
Then CB = B_1, the one-cycle input gain: relative degree one exactly when
B_1 is invertible (checked: ``analysis.rank_CB``), as the sliding design
needs; so is minimum phase (every transmission zero inside the unit
circle: ``analysis.transmission_zeros``), the screen of the order
selection (open-loop stability is recorded, not required). The states are lagged outputs and inputs, not T_soc and P_soc
(``physical_states`` false): the controller's T_soc_est/P_soc_est outputs
are NaN then. Its Kalman filter gets ``process_std`` from the model: the
RCCI model's defaults for the CA50/IMEP blocks (0.5 CAD, 5 kPa), 1e-3
(CAD, mg) for the input-lag states (known exactly).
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
from fmu_controller.linear_model import transmission_zeros
from fmu_controller.steady_map import MAP_KEY

STATES = ("CA50", "T_soc", "P_soc", "IMEP")
INPUTS = ("SOI", "FQ")
OUTPUTS = ("CA50", "IMEP")
UNITS = {"CA50": "CAD aTDC", "T_soc": "K", "P_soc": "kPa", "IMEP": "kPa", "SOI": "CAD bTDC", "FQ": "mg/cycle"}
C = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])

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


def fit(x_prev: np.ndarray, u: np.ndarray, x_next: np.ndarray, scale: np.ndarray):
    """Least-squares A, B (deviation variables) on states scaled by ``scale``."""
    n = x_prev.shape[1]
    regressors = np.hstack([x_prev / scale, u])
    theta, *_ = np.linalg.lstsq(regressors, x_next / scale, rcond=None)
    a_scaled, b_scaled = theta[:n].T, theta[n:].T
    return scale[:, None] * a_scaled / scale[None, :], scale[:, None] * b_scaled


def rms(e: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(e ** 2, axis=0))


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
        model = _identify_physical(x0, x, u0, u, holdout, settings)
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


def _held_out(A, B, test_prev, test_u, test_next):
    """One-step and free-run prediction errors on held-out data (rows: cycles)."""
    one_step = test_next - (test_prev @ A.T + test_u @ B.T)
    sim = np.empty_like(test_next)
    state = test_prev[0]
    for i in range(len(test_u)):
        state = A @ state + B @ test_u[i]
        sim[i] = state
    return one_step, test_next - sim


def _analysis(A, B, C) -> dict:
    """Open-loop eigenvalues, relative degree one (rank CB), the transmission zeros and minimum phase
    (what the sliding design needs: :func:`fmu_controller.linear_model.transmission_zeros`), observability."""
    eig = np.linalg.eigvals(A)
    CB = C @ B
    obs = np.vstack([C @ np.linalg.matrix_power(A, i) for i in range(A.shape[0])])
    zeros = transmission_zeros(A, B, C)
    return {"eig_A": [[float(e.real), float(e.imag)] for e in eig], "spectral_radius": float(max(abs(eig))),
            "rank_CB": int(np.linalg.matrix_rank(CB)), "cond_CB": float(np.linalg.cond(CB)),
            "transmission_zeros": None if zeros is None else [[float(z.real), float(z.imag)] for z in zeros],
            "minimum_phase": bool(zeros is not None and np.all(np.abs(zeros) < 1.0)),
            "observability_rank": int(np.linalg.matrix_rank(obs))}


def _fit_record(names, one_step, free_run, spread) -> dict:
    def per(values):
        return {n: float(v) for n, v in zip(names, values)}

    return {"one_step_rmse": per(rms(one_step)), "free_run_rmse": per(rms(free_run)),
            "free_run_nrmse": per(rms(free_run) / np.where(spread > 0, spread, 1.0)), "held_out_std": per(spread)}


def _identify_physical(x0, x, u0, u, holdout, settings) -> dict:
    """The 4-state model x = [CA50, T_soc, P_soc, IMEP] by least squares (module doc)."""
    dx, du = x - x0, u - u0
    # x(k) = dx[k] pairs with u(k) = du[k + 1], the input of the cycle producing x(k+1)
    x_prev, u_k, x_next = dx[:-1], du[1:], dx[1:]
    split = int(round(len(x_prev) * (1.0 - holdout)))
    scale = dx[:split].std(axis=0)
    scale[scale == 0.0] = 1.0
    A, B = fit(x_prev[:split], u_k[:split], x_next[:split], scale)
    one_step, free_run = _held_out(A, B, x_prev[split:], u_k[split:], x_next[split:])
    return {
        "description": "Linear design model x(k+1) = A x(k) + B u(k), y = C x, in deviation variables "
                       "x - x0, u - u0; identified from the engine FMU by `rcci-cosim linearize`.",
        "states": list(STATES), "inputs": list(INPUTS), "outputs": list(OUTPUTS), "units": UNITS,
        "A": A.tolist(), "B": B.tolist(), "C": C.tolist(),
        "x0": x0.tolist(), "u0": u0.tolist(),
        "timing": "x(k): outputs of engine cycle k; u(k): inputs applied in cycle k+1 (one cycle of loop delay)",
        "identification": {
            "method": "least squares on std-scaled states, seeded multi-level excitation (levels held 1-4 cycles)",
            **settings, "training_cycles": split, "held_out_cycles": len(u_k) - split,
        },
        "fit": _fit_record(STATES, one_step, free_run, x_next[split:].std(axis=0)),
        "analysis": _analysis(A, B, C),
    }


# -- black-box ARX identification (engines exposing only CA50 and IMEP) ----------------
ARX_ORDERS = (1, 2, 3)
#: order selection: the smallest (na + nb) whose validation free-run error is within this factor of the best
ORDER_TOLERANCE = 1.05
#: ... or within this absolute free-run NRMSE of it (exact data: every order above the true one fits to round-off)
ORDER_FLOOR = 1e-3
#: Kalman process noise per cycle of the output blocks (CA50 [CAD], IMEP [kPa]): the RCCI model's defaults
ARX_PROCESS_STD = (0.5, 5.0)
#: process noise of the input-lag states [CAD, mg] (known exactly; nonzero keeps the filter Riccati well posed)
ARX_INPUT_STATE_STD = 1e-3


def arx_regressors(dy: np.ndarray, du: np.ndarray, na: int, nb: int):
    """Rows k (from max(na, nb) - 1 on): phi(k) = [dy[k], .., dy[k-na+1], du[k+1], .., du[k+2-nb]], target dy[k+1]."""
    start = max(na, nb) - 1
    rows = range(start, len(dy) - 1)
    phi = np.array([np.concatenate([dy[k - i] for i in range(na)] + [du[k + 1 - j] for j in range(nb)]) for k in rows])
    return phi, dy[start + 1:], start


def arx_fit(dy, du, na: int, nb: int):
    """Least-squares ARX coefficients: (A_1..A_na, B_1..B_nb), each 2x2, on std-scaled signals."""
    phi, target, _ = arx_regressors(dy, du, na, nb)
    p, m = dy.shape[1], du.shape[1]
    sy = dy.std(axis=0)
    sy[sy == 0.0] = 1.0
    su = du.std(axis=0)
    su[su == 0.0] = 1.0
    col = np.concatenate([sy] * na + [su] * nb)
    theta, *_ = np.linalg.lstsq(phi / col, target / sy, rcond=None)
    theta = (theta / col[:, None]) * sy[None, :]  # back to physical units: target = phi @ theta
    blocks = theta.T  # (p, na*p + nb*m)
    A = [blocks[:, i * p:(i + 1) * p] for i in range(na)]
    B = [blocks[:, na * p + j * m: na * p + (j + 1) * m] for j in range(nb)]
    return A, B


def arx_realisation(A_blocks, B_blocks):
    """(A, B, C) of the ARX model in x(k) = [y(k), .., y(k-na+1), u(k-1), .., u(k-nb+1)], C = [I 0]."""
    na, nb = len(A_blocks), len(B_blocks)
    p, m = B_blocks[0].shape
    n = na * p + (nb - 1) * m
    A = np.zeros((n, n))
    B = np.zeros((n, m))
    A[:p, :na * p] = np.hstack(A_blocks)
    if nb > 1:
        A[:p, na * p:] = np.hstack(B_blocks[1:])
    B[:p] = B_blocks[0]
    for i in range(1, na):  # y(k-i) <- y(k-i+1)
        A[i * p:(i + 1) * p, (i - 1) * p:i * p] = np.eye(p)
    if nb > 1:
        off = na * p
        B[off:off + m] = np.eye(m)  # u(k-1) of the next state is u(k)
        for j in range(1, nb - 1):
            A[off + j * m:off + (j + 1) * m, off + (j - 1) * m:off + j * m] = np.eye(m)
    C = np.zeros((p, n))
    C[:, :p] = np.eye(p)
    return A, B, C


def _arx_state_rows(dy, du, na, nb):
    """The realisation's state x(k) and its input u(k) = du[k+1] for k = start .. len-2, plus x(k+1)."""
    start = max(na, nb) - 1
    xs = np.array([np.concatenate([dy[k - i] for i in range(na)] + [du[k - j] for j in range(nb - 1)])
                   for k in range(start, len(dy))])
    return xs[:-1], du[start + 1:], xs[1:]


def _free_run(A, B, C, x_first, u_rows):
    state, out = x_first, np.empty((len(u_rows), C.shape[0]))
    for i, row in enumerate(u_rows):
        state = A @ state + B @ row
        out[i] = C @ state
    return out


def identify_arx(y0, y, u0, u, holdout, settings) -> dict:
    """Black-box model from the inputs and the two outputs (module doc): ARX with order selection."""
    dy, du = y - y0, u - u0
    n_rows = len(dy)
    split = int(round((n_rows - 1) * (1.0 - holdout)))
    est = int(round(split * 0.7))  # order selection: estimate on the first 70 % of the training part
    candidates = []
    for na in ARX_ORDERS:
        for nb in ARX_ORDERS:
            Ab, Bb = arx_fit(dy[:est + 1], du[:est + 1], na, nb)
            A, B, C = arx_realisation(Ab, Bb)
            xp, uk, xn = _arx_state_rows(dy[est - 3:split + 1], du[est - 3:split + 1], na, nb)
            sim = _free_run(A, B, C, xp[0], uk)
            spread = (xn @ C.T).std(axis=0)
            err = float(np.mean(rms(xn @ C.T - sim) / np.where(spread > 0, spread, 1.0)))
            zeros = transmission_zeros(A, B, C)
            candidates.append({"na": na, "nb": nb, "validation_free_run_nrmse": err,
                               "stable": bool(max(abs(np.linalg.eigvals(A))) < 1.0),
                               "rank_CB": int(np.linalg.matrix_rank(C @ B)),
                               "minimum_phase": bool(zeros is not None and np.all(np.abs(zeros) < 1.0))})
    usable = [c for c in candidates if c["minimum_phase"] and np.isfinite(c["validation_free_run_nrmse"])]
    if not usable:
        raise ValueError("no ARX order (na, nb in 1..3) gives a minimum-phase model with an invertible one-cycle "
                         "gain CB, as the sliding design needs; the engine may not respond to SOI and FQ within "
                         "one cycle around this operating point")
    best = min(c["validation_free_run_nrmse"] for c in usable)
    chosen = min((c for c in usable if c["validation_free_run_nrmse"] <= ORDER_TOLERANCE * best + ORDER_FLOOR),
                 key=lambda c: (c["na"] + c["nb"], c["validation_free_run_nrmse"]))
    na, nb = chosen["na"], chosen["nb"]
    Ab, Bb = arx_fit(dy[:split + 1], du[:split + 1], na, nb)
    A, B, C = arx_realisation(Ab, Bb)
    # held out: cycles split .. end, the state started from measured lags
    first = max(na, nb) - 1
    xp, uk, xn = _arx_state_rows(dy[split - first:], du[split - first:], na, nb)
    one_step, free_run = _held_out(A, B, xp, uk, xn)
    one_step, free_run = one_step[:, :C.shape[0]], free_run[:, :C.shape[0]]
    spread = xn[:, :C.shape[0]].std(axis=0)
    states = [*OUTPUTS, *(f"{n}[k-{i}]" for i in range(1, na) for n in OUTPUTS),
              *(f"{n}[k-{j}]" for j in range(1, nb) for n in INPUTS)]
    units = {**{n: UNITS[n] for n in (*OUTPUTS, *INPUTS)},
             **{s: UNITS[s.split("[")[0]] for s in states if "[" in s}}
    x0 = np.concatenate([y0] * na + [u0] * (nb - 1))
    process_std = list(ARX_PROCESS_STD) * na + [ARX_INPUT_STATE_STD] * (len(INPUTS) * (nb - 1))
    return {
        "description": f"Black-box design model (ARX, na = {na}, nb = {nb}) x(k+1) = A x(k) + B u(k), y = C x, in "
                       "deviation variables; states are lagged outputs and inputs, not T_soc/P_soc; identified from "
                       "the engine FMU's inputs and its CA50 and IMEP by `rcci-cosim linearize`.",
        "states": states, "inputs": list(INPUTS), "outputs": list(OUTPUTS), "units": units,
        "A": A.tolist(), "B": B.tolist(), "C": C.tolist(), "x0": x0.tolist(), "u0": u0.tolist(),
        "physical_states": False, "process_std": process_std,
        "timing": "x(k): outputs of engine cycle k; u(k): inputs applied in cycle k+1 (one cycle of loop delay)",
        "identification": {
            "method": "ARX least squares on std-scaled signals, orders na, nb in 1..3 chosen on a validation part "
                      f"(last 30 % of the training cycles; smallest na + nb within {ORDER_TOLERANCE:g} x the best "
                      f"free-run NRMSE + {ORDER_FLOOR:g}), realised with C = [I 0] so that CB = B_1",
            **settings, "training_cycles": split, "held_out_cycles": len(uk),
            "orders": {"na": na, "nb": nb}, "order_selection": candidates,
        },
        "fit": _fit_record(OUTPUTS, one_step, free_run, spread),
        "analysis": _analysis(A, B, C),
    }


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
