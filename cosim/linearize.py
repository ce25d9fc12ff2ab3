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
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Dict, Optional

import numpy as np

from cosim import heartbeat
from cosim.fmu_io import FMUInstance, read_description
from cosim.openloop import cycle_period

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


def collect(plant_path, u: np.ndarray, u0: np.ndarray, settle_cycles: int,
            parameters: Optional[Dict[str, object]] = None):
    """Run the FMU: settle at u0, then apply ``u`` row by row (one row a cycle).

    Returns (x_ss at u0, states per cycle), the state rows aligned with ``u``.
    """
    parameters = dict(parameters or {})
    with FMUInstance(plant_path, "plant") as plant:
        period = cycle_period(plant, parameters)
        plant.set(dict(zip(INPUTS, u0)))
        plant.initialize(0.0, parameters)
        k = 0

        def cycle(inputs):
            nonlocal k
            heartbeat.current.cycle = k + 1
            plant.set(dict(zip(INPUTS, inputs)))
            plant.do_step(k * period, period)
            k += 1
            return list(plant.get(STATES).values())

        for _ in range(settle_cycles):
            x_ss = cycle(u0)
        x = np.array([cycle(row) for row in u])
        return np.array(x_ss), x, plant.description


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


def identify(plant_path, u0=None, cycles=DEFAULTS["cycles"], amplitude_SOI=DEFAULTS["amplitude_SOI"],
             amplitude_FQ=DEFAULTS["amplitude_FQ"], seed=DEFAULTS["seed"],
             settle_cycles=DEFAULTS["settle_cycles"], holdout=DEFAULTS["holdout"],
             parameters: Optional[Dict[str, object]] = None) -> dict:
    """Identify (A, B) from the FMU; returns the JSON-ready model dictionary.

    ValueError, before the FMU is loaded, for fewer than :data:`MIN_CYCLES`
    cycles, a seed that is not an integer >= 0, fewer than one settle cycle, a
    hold-out fraction outside (0, 1) or an amplitude that is not a number > 0.
    """
    _check_settings(cycles, seed, settle_cycles, holdout, amplitude_SOI, amplitude_FQ)
    start = {v.name: v.start for v in read_description(plant_path).modelVariables}
    u0 = np.array([float(start[n]) for n in INPUTS] if u0 is None else u0, dtype=float)
    amplitude = np.array([amplitude_SOI, amplitude_FQ])
    u = excitation(cycles, u0, amplitude, seed)
    x0, x, description = collect(plant_path, u, u0, settle_cycles, parameters)
    dx, du = x - x0, u - u0
    # x(k) = dx[k] pairs with u(k) = du[k + 1], the input of the cycle producing x(k+1)
    x_prev, u_k, x_next = dx[:-1], du[1:], dx[1:]
    split = int(round(len(x_prev) * (1.0 - holdout)))
    scale = dx[:split].std(axis=0)
    scale[scale == 0.0] = 1.0
    A, B = fit(x_prev[:split], u_k[:split], x_next[:split], scale)

    test_prev, test_u, test_next = x_prev[split:], u_k[split:], x_next[split:]
    one_step = test_next - (test_prev @ A.T + test_u @ B.T)
    sim = np.empty_like(test_next)
    state = test_prev[0]
    for i in range(len(test_u)):
        state = A @ state + B @ test_u[i]
        sim[i] = state
    free_run = test_next - sim
    spread = test_next.std(axis=0)

    def per_state(values):
        return {n: float(v) for n, v in zip(STATES, values)}

    eig = np.linalg.eigvals(A)
    CB = C @ B
    obs = np.vstack([C @ np.linalg.matrix_power(A, i) for i in range(A.shape[0])])
    return {
        "description": "Linear design model x(k+1) = A x(k) + B u(k), y = C x, in deviation variables "
                       "x - x0, u - u0; identified from the engine FMU by `rcci-cosim linearize`.",
        "states": list(STATES), "inputs": list(INPUTS), "outputs": list(OUTPUTS), "units": UNITS,
        "A": A.tolist(), "B": B.tolist(), "C": C.tolist(),
        "x0": x0.tolist(), "u0": u0.tolist(),
        "timing": "x(k): outputs of engine cycle k; u(k): inputs applied in cycle k+1 (one cycle of loop delay)",
        "plant": {"model_name": description.modelName, "guid": description.guid,
                  "generation_tool": description.generationTool, "parameters": dict(parameters or {})},
        "identification": {
            "method": "least squares on std-scaled states, seeded multi-level excitation (levels held 1-4 cycles)",
            "cycles": cycles, "settle_cycles": settle_cycles, "seed": seed,
            "amplitude": {"SOI": amplitude_SOI, "FQ": amplitude_FQ},
            "training_cycles": split, "held_out_cycles": len(test_u),
        },
        "fit": {
            "one_step_rmse": per_state(rms(one_step)),
            "free_run_rmse": per_state(rms(free_run)),
            "free_run_nrmse": per_state(rms(free_run) / spread),
            "held_out_std": per_state(spread),
        },
        "analysis": {
            "eig_A": [[float(e.real), float(e.imag)] for e in eig],
            "spectral_radius": float(max(abs(eig))),
            "rank_CB": int(np.linalg.matrix_rank(CB)),
            "cond_CB": float(np.linalg.cond(CB)),
            "observability_rank": int(np.linalg.matrix_rank(obs)),
        },
    }


def write_model(model: dict, path) -> Path:
    """Write ``model`` as strict JSON; ValueError (nothing written) if it holds NaN or inf."""
    path = Path(path)
    try:
        text = json.dumps(model, indent=2, allow_nan=False) + "\n"
    except ValueError as exc:
        raise ValueError(f"{path}: not written: the model holds a non-finite number, which strict JSON cannot "
                         f"represent ({exc})") from None
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def summary(model: dict) -> str:
    a, f = model["analysis"], model["fit"]
    eig = ", ".join(f"{re:.3f}{im:+.3f}j" if im else f"{re:.3f}" for re, im in a["eig_A"])
    lines = [
        f"eig(A): {eig}  (spectral radius {a['spectral_radius']:.3f})",
        f"rank(CB) = {a['rank_CB']} (relative degree one: {a['rank_CB'] == 2}), cond(CB) = {a['cond_CB']:.1f}",
        f"observability rank of (A, C) = {a['observability_rank']} of {len(model['states'])}",
        "held-out prediction error (RMSE; free run also as fraction of the signal std):",
    ]
    for n in model["states"]:
        lines.append(f"  {n:6s} one-step {f['one_step_rmse'][n]:9.4g}   free-run {f['free_run_rmse'][n]:9.4g}"
                     f"   ({f['free_run_nrmse'][n]:.3f} of std {f['held_out_std'][n]:.4g}) {UNITS[n]}")
    return "\n".join(lines)
