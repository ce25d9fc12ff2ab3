"""Invariant set for tracking, T of Eq. 17, for the augmented state w = [x; y~_d].

Construction (Gilbert & Tan 1991, with the steady-state tightening of
Limon et al. 2008):

* Augmented dynamics ``w+ = A_eq w`` (Eq. 16) under the terminal law
  ``u = K x + L y~_d`` (Eq. 11).  ``A_eq`` has ``m`` eigenvalues at exactly 1
  (the constant ``y~_d``), so the maximal admissible set of ``W_eq`` (Eq. 15)
  is not finitely determined.
* Fix: for a fixed ``y~_d`` the terminal law converges to the steady state
  ``x_s = Mx y~_d``, ``u_s = Mu y~_d``.  These steady-state constraints are
  contracted by ``lam`` in (0, 1) around a centre ``(x_c, u_c)`` (the operating
  point, i.e. the origin of the deviation variables, when it is strictly
  inside the constraints; otherwise the Chebyshev centre of the admissible
  steady-state references):

      Fx Mx y~ <= lam fx + (1 - lam) Fx x_c,   Fu Mu y~ <= lam fu + (1 - lam) Fu u_c

  They only involve ``y~_d``, which ``A_eq`` leaves unchanged, so they are
  invariant by construction.  With them the set is finitely determined and
  tends to the true one as ``lam -> 1``.
* Gilbert-Tan: ``O_0 = W_eq ∩ S_lam``; at step k, for every row ``h_i`` of
  ``W_eq`` solve the LP ``max h_i A_eq^(k+1) w`` over ``O_k`` (scipy HiGHS).
  Rows that can be violated (beyond ``tol * max(1, |h_i|)``, rows normalised,
  unbounded LPs counted as violated) are appended; when none can, ``O_k`` is
  the set.  ``max_iter`` caps the iterations (RuntimeError when hit).
* Clean-up: zero rows dropped, rows normalised to unit 2-norm, exact
  duplicates merged (``minrep`` keeps duplicates), redundant rows removed with
  ``daqp.minrep`` (one LP per row with HiGHS if the installed daqp has no
  ``minrep``).  ``minrep`` is run on the set mapped to its bounding box
  [-1, 1]^d (on the raw K / kPa / CAD coordinates it dropped non-redundant rows)
  and every row it drops is confirmed redundant by an LP.
* Check: ``A_eq T ⊆ T`` and ``T ⊆ W_eq`` by one LP per row (RuntimeError if
  violated beyond ``check_tol``).

The polytope is ``{w : F w <= f}`` in DEVIATION variables.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linprog

from .sliding import SlidingDesign

try:  # pragma: no cover - depends on the installed daqp
    import daqp
    _HAS_MINREP = hasattr(daqp, "minrep")
except Exception:  # pragma: no cover
    _HAS_MINREP = False

__all__ = ["Polytope", "TerminalSet", "box_rows", "tracking_invariant_set",
           "remove_redundant", "normalise_rows", "lp_max"]


@dataclass
class Polytope:
    """``{v : F v <= f}``."""

    F: np.ndarray
    f: np.ndarray

    def __post_init__(self) -> None:
        self.F = np.atleast_2d(np.asarray(self.F, dtype=float))
        self.f = np.asarray(self.f, dtype=float).reshape(-1)
        if self.F.shape[0] != self.f.size:
            raise ValueError(f"Polytope: F has {self.F.shape[0]} rows but f has {self.f.size}")

    @property
    def n_rows(self) -> int:
        return self.F.shape[0]

    @property
    def dim(self) -> int:
        return self.F.shape[1]

    def contains(self, v, tol: float = 1e-9) -> bool:
        return bool(np.all(self.F @ np.asarray(v, float) <= self.f + tol))

    def max_violation(self, v) -> float:
        """max_i (F v - f)_i for one point (n,) or many points (n, N) -> (N,)."""
        v = np.asarray(v, float)
        r = self.F @ v - (self.f if v.ndim == 1 else self.f[:, None])
        return r.max(axis=0)

    def chebyshev_center(self) -> tuple[np.ndarray, float]:
        """Centre and radius of the largest inscribed ball (radius <= 0: empty/flat)."""
        norms = np.linalg.norm(self.F, axis=1)
        c = np.zeros(self.dim + 1)
        c[-1] = -1.0
        res = linprog(c, A_ub=np.hstack([self.F, norms[:, None]]), b_ub=self.f,
                      bounds=[(None, None)] * self.dim + [(None, 1e6)], method="highs")
        if res.status != 0:
            return np.full(self.dim, np.nan), -np.inf
        return res.x[:-1], float(res.x[-1])


@dataclass
class TerminalSet(Polytope):
    """The invariant set for tracking with construction statistics."""

    lam: float = 0.99
    iterations: int = 0
    compute_time: float = 0.0
    rows_before_reduction: int = 0
    invariance_violation: float = np.nan     # max_j max_{w in T} F_j A_eq w - f_j
    admissibility_violation: float = np.nan  # max_i max_{w in T} h_i w - h_i (W_eq rows)
    W_eq: Polytope | None = None
    steady_state: Polytope | None = None     # the lam-contracted steady-state rows (on y~ only)
    A_eq: np.ndarray | None = field(default=None, repr=False)


def box_rows(lo, hi, M=None) -> tuple[np.ndarray, np.ndarray]:
    """Rows of ``lo <= M v <= hi`` as ``F v <= f`` (infinite bounds dropped)."""
    lo = np.asarray(lo, float).reshape(-1)
    hi = np.asarray(hi, float).reshape(-1)
    M = np.eye(lo.size) if M is None else np.atleast_2d(np.asarray(M, float))
    rows, rhs = [], []
    for i in range(M.shape[0]):
        if np.isfinite(hi[i]):
            rows.append(M[i])
            rhs.append(hi[i])
        if np.isfinite(lo[i]):
            rows.append(-M[i])
            rhs.append(-lo[i])
    if not rows:
        return np.zeros((0, M.shape[1])), np.zeros(0)
    return np.array(rows), np.array(rhs)


def normalise_rows(F, f, zero_tol: float = 1e-12):
    """Unit 2-norm rows; all-zero rows dropped (ValueError if such a row is infeasible)."""
    F = np.atleast_2d(np.asarray(F, float))
    f = np.asarray(f, float).reshape(-1)
    norms = np.linalg.norm(F, axis=1)
    zero = norms <= zero_tol
    if np.any(f[zero] < -1e-9):
        raise ValueError("constraint set is empty: a zero row has a negative right-hand side")
    keep = ~zero
    return F[keep] / norms[keep, None], f[keep] / norms[keep]


def lp_max(c, F, f):
    """max c.w s.t. F w <= f (HiGHS). Returns (value, status): status 0 ok, 2 infeasible (-inf),
    3 unbounded (inf); RuntimeError on any other solver outcome."""
    res = linprog(-c, A_ub=F, b_ub=f, bounds=(None, None), method="highs")
    if res.status == 0:
        return -res.fun, 0
    if res.status == 3:
        return np.inf, 3
    if res.status == 2:
        return -np.inf, 2
    raise RuntimeError(f"HiGHS LP failed: {res.message}")


def remove_redundant(F, f, tol: float = 1e-9, use_daqp: bool = True):
    """Drop zero rows, normalise, merge duplicates, then remove redundant rows."""
    F, f = normalise_rows(F, f)
    if F.shape[0] == 0:
        return F, f
    # merge (numerically) identical rows, keeping the tightest right-hand side
    key = np.round(F, 10)
    order = np.lexsort(np.vstack([f, key.T[::-1]]))
    F, f, key = F[order], f[order], key[order]
    first = np.ones(F.shape[0], bool)
    first[1:] = np.any(key[1:] != key[:-1], axis=1)
    F, f = F[first], f[first]
    if use_daqp and _HAS_MINREP:
        # minrep is sensitive to badly scaled coordinates (K vs kPa vs CAD): run it on the
        # set mapped to its bounding box [-1, 1]^d, then confirm every removed row by an LP.
        dim = F.shape[1]
        lo = np.empty(dim)
        hi = np.empty(dim)
        for j in range(dim):
            e = np.zeros(dim)
            e[j] = 1.0
            hi[j], st_hi = lp_max(e, F, f)
            lo[j], st_lo = lp_max(-e, F, f)
            lo[j] = -lo[j]
            if st_hi or st_lo:
                break
        else:
            half = np.maximum((hi - lo) / 2.0, 1e-12)
            mid = (hi + lo) / 2.0
            Fs, fs = normalise_rows(F * half, f - F @ mid)
            red = np.asarray(daqp.minrep(np.ascontiguousarray(Fs), np.ascontiguousarray(fs)))
            keep = red == 0
            for i in np.flatnonzero(~keep):
                val, st = lp_max(F[i], F[keep], f[keep])
                if st != 0 or val > f[i] + tol * max(1.0, abs(f[i])):
                    keep[i] = True
            return F[keep], f[keep]
    keep = np.ones(F.shape[0], bool)
    for i in range(F.shape[0]):
        keep[i] = False
        rel_f = f.copy()
        rel_f[i] += 1.0
        idx = keep.copy()
        idx[i] = True
        val, st = lp_max(F[i], F[idx], np.where(idx, rel_f, f)[idx])
        if st != 0 or val > f[i] + tol * max(1.0, abs(f[i])):
            keep[i] = True
    return F[keep], f[keep]


def tracking_invariant_set(design: SlidingDesign, Fx, fx, Fu, fu, lam: float = 0.99,
                           max_iter: int = 100, tol: float = 1e-7, check: bool = True,
                           check_tol: float = 1e-6, use_daqp_minrep: bool = True) -> TerminalSet:
    """T of Eq. 17 for ``X = {x: Fx x <= fx}``, ``U = {u: Fu u <= fu}`` (deviation variables).

    Parameters
    ----------
    design : SlidingDesign providing K, L, A_eq, Mx, Mu.
    lam : steady-state contraction factor in (0, 1) (default 0.99).
    max_iter : Gilbert-Tan iteration cap (RuntimeError when reached).
    tol : relative violation tolerance of the termination test (rows normalised).
    check : verify ``A_eq T ⊆ T`` and ``T ⊆ W_eq`` afterwards (RuntimeError beyond check_tol).
    """
    t0 = time.perf_counter()
    lam = float(lam)
    if not (np.isfinite(lam) and 0.0 < lam < 1.0):
        raise ValueError(f"lam (lambda) must be in (0, 1), got {lam!r}")
    if not design.rho_cl < 1.0:
        raise ValueError(f"A + B K is not stable (spectral radius {design.rho_cl:.6g}); "
                         "the invariant set is not finitely determined")
    n, m = design.n, design.m
    Fx = np.atleast_2d(np.asarray(Fx, float)).reshape(-1, n)
    Fu = np.atleast_2d(np.asarray(Fu, float)).reshape(-1, m)
    fx = np.asarray(fx, float).reshape(-1)
    fu = np.asarray(fu, float).reshape(-1)
    for nm, v in (("fx", fx), ("fu", fu)):
        if not np.all(np.isfinite(v)):
            raise ValueError(f"{nm} must be finite, got {v.tolist()}")
    K, L, A_eq = design.K, design.L, design.A_eq

    # W_eq (Eq. 15) on w = [x; y~]
    H0 = np.vstack([np.hstack([Fx, np.zeros((Fx.shape[0], m))]), np.hstack([Fu @ K, Fu @ L])])
    h0 = np.concatenate([fx, fu])
    H0, h0 = normalise_rows(H0, h0)
    W_eq = Polytope(H0, h0)

    # lam-contracted steady-state constraints (y~ only)
    Sy = np.vstack([Fx @ design.Mx, Fu @ design.Mu])
    sy = np.concatenate([fx, fu])
    if np.all(sy > 1e-9):
        yc = np.zeros(m)                          # operating point strictly inside: contract to it
    else:
        yc, r = Polytope(*normalise_rows(Sy, sy)).chebyshev_center()
        if not r > 0:
            raise ValueError("no admissible steady state: the steady-state constraint set is empty or flat")
    S_rows = np.hstack([np.zeros((Sy.shape[0], n)), Sy])
    s_rhs = lam * sy + (1.0 - lam) * (Sy @ yc)
    S_rows, s_rhs = normalise_rows(S_rows, s_rhs)
    steady = Polytope(S_rows[:, n:], s_rhs)

    R = np.vstack([H0, S_rows])
    r = np.concatenate([h0, s_rhs])
    _, rad = Polytope(R, r).chebyshev_center()
    if not rad > 0:
        raise ValueError("W_eq ∩ steady-state set is empty or has no interior: check the constraints "
                         "(is the operating point admissible?)")

    Ak = A_eq.copy()
    converged = False
    it = 0
    for it in range(1, max_iter + 1):
        cand = H0 @ Ak
        new_rows, new_rhs = [], []
        for i in range(cand.shape[0]):
            c = cand[i]
            nc = np.linalg.norm(c)
            if nc <= 1e-12:
                continue
            val, st = lp_max(c / nc, R, r)
            if st == 2:
                raise RuntimeError("Gilbert-Tan: the current set became empty (LP infeasible)")
            hi = h0[i] / nc
            if st == 3 or val > hi + tol * max(1.0, abs(hi)):
                new_rows.append(c / nc)
                new_rhs.append(hi)
        if not new_rows:
            converged = True
            break
        R = np.vstack([R, np.array(new_rows)])
        r = np.concatenate([r, np.array(new_rhs)])
        Ak = Ak @ A_eq
    if not converged:
        raise RuntimeError(f"Gilbert-Tan did not converge within max_iter={max_iter} iterations "
                           f"({R.shape[0]} rows); try a smaller lam")
    rows_before = R.shape[0]
    F, f = remove_redundant(R, r, use_daqp=use_daqp_minrep)
    T = TerminalSet(F=F, f=f, lam=lam, iterations=it, rows_before_reduction=rows_before,
                    W_eq=W_eq, steady_state=steady, A_eq=A_eq)
    if check:
        FA = F @ A_eq
        inv = max(lp_max(FA[j], F, f)[0] - f[j] for j in range(F.shape[0]))
        adm = max(lp_max(H0[i], F, f)[0] - h0[i] for i in range(H0.shape[0]))
        T.invariance_violation = float(inv)
        T.admissibility_violation = float(adm)
        if inv > check_tol or adm > check_tol:
            raise RuntimeError(f"terminal set check failed: A_eq T ⊆ T violated by {inv:.3g}, "
                               f"T ⊆ W_eq violated by {adm:.3g}")
    T.compute_time = time.perf_counter() - t0
    return T
