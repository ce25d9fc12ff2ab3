"""The PSSC's condensed QP/SOCP data (pssc.py): built once, constant except for the affine per-cycle vectors.

With ``z = [U (N m); y~ (m); t (m)]`` and ``p = [x (n); y_d (m)]`` (deviation variables, y_d = y_d(k+N)):

* prediction: ``X = Phi x + Gamma U`` over x(k) .. x(k+N) and ``Xi = Px x + PU U + Py y~`` (Eq. 18,
  xi(k+i), i = 0..N-1; pssc.py "Indexing");
* cost rows ``R = Rz z + Rp p + Rd delta + Ru u(k-1)``: the weighted Xi and PSSC+'s tracking and move rows
  (pssc.py "Tracking and move cost");
* constraints ``bl <= Ag z <= bu``: output bounds on x(k+1) .. x(k+N-1), the terminal set (Eq. 17) on
  ``[x(k+N); y~]`` and the L1 slacks;
* objective: the QP's constant Hessian H and ``f = Mf p + cf (+ Md delta + Mu u(k-1))``, or the SOCP's cone
  offset ``Ms p (+ Rd delta + Ru u(k-1))``;
* all per-cycle vectors as one affine map ``v = Mall p + call = [f; bu; bl (; cone offset)]``.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["INF", "Prediction", "CostRows", "Constraints", "Objective", "prediction", "cost_rows",
           "constraints", "objective", "vector_map"]

INF = 1e30  # DAQP's infinity


class Prediction(NamedTuple):
    """X = Phi x + Gamma U over x(k) .. x(k+N); Xi = Px x + PU U + Py y~ (xi(k+i), i = 0..N-1)."""
    Phi: np.ndarray
    Gamma: np.ndarray
    Px: np.ndarray
    PU: np.ndarray
    Py: np.ndarray


class CostRows(NamedTuple):
    """R = Rz z + Rp p + Rd delta + Ru u(k-1); WE, WPx: the weighted Xi's z and x parts (the QP's Hessian)."""
    Rz: np.ndarray
    Rp: np.ndarray
    Rd: np.ndarray
    Ru: np.ndarray
    WE: np.ndarray
    WPx: np.ndarray


class Constraints(NamedTuple):
    """bl <= Ag z <= bu with bu = Mu p + cu, bl = Ml p + cl; n_output_rows of them bound the outputs."""
    Ag: np.ndarray
    Mu: np.ndarray
    cu: np.ndarray
    Ml: np.ndarray
    cl: np.ndarray
    n_output_rows: int


class Objective(NamedTuple):
    """The QP's Hessian H (None for the SOCP); f = Mf p + cf (+ Md delta + Mu u(k-1), QP; Md = Mu = None
    for the SOCP) and the SOCP's cone offset Ms p (no rows for the QP)."""
    H: np.ndarray | None
    Mf: np.ndarray
    cf: np.ndarray
    Md: np.ndarray | None
    Mu: np.ndarray | None
    Ms: np.ndarray


def prediction(design, N: int) -> Prediction:
    """Condensed predictions of the sliding design's model over the horizon N."""
    n, m = design.n, design.m
    A, B = design.A, design.B
    nU = N * m
    Phi = np.zeros(((N + 1) * n, n))
    Gam = np.zeros(((N + 1) * n, nU))
    Ai = np.eye(n)
    for i in range(N + 1):
        Phi[i * n:(i + 1) * n] = Ai
        for j in range(i):
            Gam[i * n:(i + 1) * n, j * m:(j + 1) * m] = np.linalg.matrix_power(A, i - 1 - j) @ B
        Ai = A @ Ai
    S = design.GA_bG
    Px = np.zeros((nU, n))
    PU = np.zeros((nU, nU))
    Py = np.zeros((nU, m))
    Ib = np.eye(m) + design.beta
    for i in range(N):
        r = slice(i * m, (i + 1) * m)
        Px[r] = S @ Phi[i * n:(i + 1) * n]
        PU[r] = S @ Gam[i * n:(i + 1) * n]
        PU[r, i * m:(i + 1) * m] += design.GB
        Py[r] = -Ib
    return Prediction(Phi, Gam, Px, PU, Py)


def cost_rows(design, N: int, pred: Prediction, xi_weight, track_weight, move_weight) -> CostRows:
    """The weighted Xi (Eq. 18) and, with a track weight > 0, the weighted tracking errors e(k+i) =
    C x(k+i) - r(k+i), r = y~ + delta, i = 1..N, with a move weight > 0 the weighted input moves
    u(k+i) - u(k+i-1), i = 0..N-1 (PSSC+)."""
    n, m = design.n, design.m
    nU, nd = N * m, N * m
    nz = nU + 2 * m
    C, Phi, Gam = design.G, pred.Phi, pred.Gamma
    Wt, Wm = track_weight, move_weight
    npar = n + m
    Wb = np.tile(xi_weight, N)
    E = np.hstack([pred.PU, pred.Py, np.zeros((nU, m))])  # Xi = E z + Px x
    WE = Wb[:, None] * E
    WPx = Wb[:, None] * pred.Px
    Rd = np.zeros((nU, nd))
    for i in range(N):
        r = slice(i * m, (i + 1) * m)
        Rd[r, i * m:(i + 1) * m] = -design.beta      # -(r(i+1) + beta r(i)), r = y~ + delta
        if i + 1 < N:
            Rd[r, (i + 1) * m:(i + 2) * m] = -np.eye(m)
    Rz, Rp, Rd = WE, np.hstack([WPx, np.zeros((nU, m))]), Wb[:, None] * Rd
    if np.any(Wt > 0):
        Wtb = np.tile(Wt, N)
        Tz = np.zeros((nU, nz))
        Tp = np.zeros((nU, npar))
        Td = np.zeros((nU, nd))
        for i in range(1, N + 1):
            r = slice((i - 1) * m, i * m)
            Tz[r, :nU] = C @ Gam[i * n:(i + 1) * n]
            Tz[r, nU:nU + m] = -np.eye(m)
            Tp[r, :n] = C @ Phi[i * n:(i + 1) * n]
            if i < N:
                Td[r, i * m:(i + 1) * m] = -np.eye(m)
        Rz = np.vstack([Rz, Wtb[:, None] * Tz])
        Rp = np.vstack([Rp, Wtb[:, None] * Tp])
        Rd = np.vstack([Rd, Wtb[:, None] * Td])
    # the move rows Dz z + Du u(k-1), u(k-1) = the last command (PSSC.add_last_input)
    Ru = np.zeros((Rz.shape[0], m))
    if np.any(Wm > 0):
        Wmb = np.tile(Wm, N)[:, None]
        Dz = np.zeros((nU, nz))
        Dz[:, :nU] = np.eye(nU) - np.eye(nU, k=-m)
        Du = np.zeros((nU, m))
        Du[:m] = -np.eye(m)
        Rz = np.vstack([Rz, Wmb * Dz])
        Rp = np.vstack([Rp, np.zeros((nU, npar))])
        Rd = np.vstack([Rd, np.zeros((nU, nd))])
        Ru = np.vstack([Ru, Wmb * Du])
    return CostRows(Rz, Rp, Rd, Ru, WE, WPx)


def constraints(design, T, N: int, pred: Prediction, y_lo, y_hi) -> Constraints:
    """General rows bl <= Ag z <= bu, each bound affine in p = [x; y_d]: output bounds (finite sides) on
    x(k+1) .. x(k+N-1), the terminal set T on [x(k+N); y~] (Eq. 17) and the L1 slacks -t <= y~ - y_d <= t."""
    n, m = design.n, design.m
    nU = N * m
    nz = nU + 2 * m
    C, Phi, Gam = design.G, pred.Phi, pred.Gamma
    npar = n + m
    rows, Mu_, cu_, Ml_, cl_ = [], [], [], [], []
    for i in range(1, N):   # output constraints on x(k+1) .. x(k+N-1)
        CG = C @ Gam[i * n:(i + 1) * n]
        CP = C @ Phi[i * n:(i + 1) * n]
        for j in range(m):
            if not (np.isfinite(y_lo[j]) or np.isfinite(y_hi[j])):
                continue
            row = np.zeros(nz)
            row[:nU] = CG[j]
            rows.append(row)
            Mu_.append(np.concatenate([-CP[j], np.zeros(m)]))
            Ml_.append(np.concatenate([-CP[j], np.zeros(m)]))
            cu_.append(y_hi[j] if np.isfinite(y_hi[j]) else INF)
            cl_.append(y_lo[j] if np.isfinite(y_lo[j]) else -INF)
            if not np.isfinite(y_hi[j]):
                Mu_[-1] = np.zeros(npar)
            if not np.isfinite(y_lo[j]):
                Ml_[-1] = np.zeros(npar)
    n_output_rows = len(rows)
    # terminal set: Fx (A^N x + Gamma_N U) + Fy y~ <= f
    Fx, Fy = T.F[:, :n], T.F[:, n:]
    GN = Gam[N * n:]
    AN = Phi[N * n:]
    for j in range(T.n_rows):
        row = np.zeros(nz)
        row[:nU] = Fx[j] @ GN
        row[nU:nU + m] = Fy[j]
        rows.append(row)
        Mu_.append(np.concatenate([-(Fx[j] @ AN), np.zeros(m)]))
        cu_.append(T.f[j])
        Ml_.append(np.zeros(npar))
        cl_.append(-INF)
    # L1 slacks: y~ - t <= y_d  and  y~ + t >= y_d
    for sign, upper in ((-1.0, True), (1.0, False)):
        for j in range(m):
            row = np.zeros(nz)
            row[nU + j] = 1.0
            row[nU + m + j] = sign
            rows.append(row)
            e = np.zeros(npar)
            e[n + j] = 1.0
            Mu_.append(e if upper else np.zeros(npar))
            cu_.append(0.0 if upper else INF)
            Ml_.append(np.zeros(npar) if upper else e)
            cl_.append(-INF if upper else 0.0)
    return Constraints(np.array(rows), np.array(Mu_), np.array(cu_), np.array(Ml_), np.array(cl_), n_output_rows)


def objective(kind: str, n: int, m: int, nU: int, cost: CostRows, reg: float, offset_weight) -> Objective:
    """The objective ``kind`` ("qp": ||W Xi||^2 + .., "socp": the cone) with the regularisation eps = ``reg``
    on y~ and t and the offset weight c on t."""
    nz = nU + 2 * m
    iy, it = slice(nU, nU + m), slice(nU + m, nz)
    Rz, Rd, WE = cost.Rz, cost.Rd, cost.WE
    npar = n + m
    D = np.zeros(nz)
    D[iy] = 1.0
    D[it] = 1.0
    if kind == "qp":                  # Rz[nU:]: the tracking and move rows (PSSC+; none without their weights)
        H = 2.0 * (WE.T @ WE) + 2.0 * reg * np.diag(D) + 2.0 * (Rz[nU:].T @ Rz[nU:])
        # f = 2 Rz' (Rp p + Rd delta) + [0; -2 reg y_d; c]
        Mf = np.zeros((nz, npar))
        Mf[:, :n] = 2.0 * WE.T @ cost.WPx
        Mf[iy, n:] = -2.0 * reg * np.eye(m)
        Mf += 2.0 * Rz[nU:].T @ cost.Rp[nU:]
        cf = np.zeros(nz)
        cf[it] = offset_weight
        return Objective(0.5 * (H + H.T), Mf, cf, 2.0 * Rz.T @ Rd, 2.0 * Rz.T @ cost.Ru, np.zeros((0, npar)))
    Mf = np.zeros((nz + 1, npar))
    Mf[iy, n:] = -2.0 * reg * np.eye(m)
    cf = np.zeros(nz + 1)
    cf[it] = offset_weight
    cf[nz] = 1.0  # tau
    return Objective(None, Mf, cf, None, None, cost.Rp)     # the cone's affine part Rp p (+ Rd delta)


def vector_map(obj: Objective, cons: Constraints, u_lo, u_hi, N: int):
    """One affine map for all per-cycle vectors, ``v = Mall p + call = [f; bu_full; bl_full]`` (SOCP: and the
    cone offset), bu_full / bl_full = [simple bounds on U (N m); general rows].  Returns (Mall, call, nf, nb):
    the lengths of f and of each bound vector."""
    nU = N * len(u_lo)
    nf = obj.Mf.shape[0]
    nb = nU + cons.Ag.shape[0]
    nv = nf + 2 * nb + obj.Ms.shape[0]
    Mall = np.zeros((nv, obj.Mf.shape[1]))
    call = np.zeros(nv)
    Mall[:nf] = obj.Mf
    call[:nf] = obj.cf
    call[nf:nf + nU] = np.tile(u_hi, N)
    Mall[nf + nU:nf + nb] = cons.Mu
    call[nf + nU:nf + nb] = cons.cu
    call[nf + nb:nf + nb + nU] = np.tile(u_lo, N)
    Mall[nf + nb + nU:nf + 2 * nb] = cons.Ml
    call[nf + nb + nU:nf + 2 * nb] = cons.cl
    Mall[nf + 2 * nb:] = obj.Ms
    return np.ascontiguousarray(Mall), call, nf, nb
