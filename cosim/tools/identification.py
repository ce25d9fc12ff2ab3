"""Least-squares identification of the linear design model from recorded cycles (plain numpy, FMI-free).

The data come from :mod:`cosim.tools.linearize`, which excites the engine FMU
and records, in deviation variables and contract units, the model and the
indexing described there: x(k) holds the outputs of engine cycle k, u(k) is
the input applied in cycle k+1.

Physical model (:func:`identify_physical`), x = [CA50, T_soc, P_soc, IMEP]:
[A B] comes from least squares on states scaled by their standard deviation.
The last ``holdout`` fraction of the data is held out: the one-step and the
free-run prediction errors are computed there.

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

import numpy as np

from fmu_controller.linear_model import transmission_zeros

STATES = ("CA50", "T_soc", "P_soc", "IMEP")
INPUTS = ("SOI", "FQ")
OUTPUTS = ("CA50", "IMEP")
UNITS = {"CA50": "CAD aTDC", "T_soc": "K", "P_soc": "kPa", "IMEP": "kPa", "SOI": "CAD bTDC", "FQ": "mg/cycle"}
C = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])


def fit(x_prev: np.ndarray, u: np.ndarray, x_next: np.ndarray, scale: np.ndarray):
    """Least-squares A, B (deviation variables) on states scaled by ``scale``."""
    n = x_prev.shape[1]
    regressors = np.hstack([x_prev / scale, u])
    theta, *_ = np.linalg.lstsq(regressors, x_next / scale, rcond=None)
    a_scaled, b_scaled = theta[:n].T, theta[n:].T
    return scale[:, None] * a_scaled / scale[None, :], scale[:, None] * b_scaled


def rms(e: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(e ** 2, axis=0))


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


def identify_physical(x0, x, u0, u, holdout, settings) -> dict:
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
