"""Second-order discrete sliding-mode quantities (paper Eq. 3-16), relative degree one.

For outputs of relative degree one (``C B`` invertible) the paper's sliding
function Eq. 3-4 reduces to ``s(k) = y(k) - y_d(k)``: ``alpha_{i,0} = 1``,
``l_i = 0``, hence

    G = C,     H(k) = y_d(k),     H~ = I                     (Eq. 4, 9)
    xi(k) = s(k+1) + beta s(k)                               (Eq. 5)
          = (G A + beta G) x(k) + G B u(k) - (H(k+1) + beta H(k))

``xi(k) = 0`` solved for ``u(k)`` is the equivalent control of Eq. 7:

    u_eq(k) = -(GB)^-1 [ (GA + beta G) x(k) - (H(k+1) + beta H(k)) ]

With a constant virtual reference ``y~_d`` (Eq. 8, 10-11):

    u_eq = K x + L y~_d,   K = -(GB)^-1 (GA + beta G),   L = (GB)^-1 (I + beta) H~

and the augmented system ``w = [x; y~_d]``, ``w+ = A_eq w`` (Eq. 13-16):

    A_eq = [[A + B K, B L], [0, I]].

Under ``u_eq`` the sliding variable obeys ``s(k+1) = -beta s(k)``: with a
diagonal ``beta = diag(b_i)``, ``b_i = 0`` is dead-beat, ``-1 < b_i < 0``
gives a monotone exponential approach (rate ``|b_i|`` per cycle) and
``0 < b_i < 1`` an alternating one.  The remaining ``n - m`` eigenvalues of
``A + B K`` are the transmission zeros of ``(A, B, C)``: the model must be
minimum phase for ``A + B K`` to be stable (checked by ``SlidingDesign``).

All quantities here are in DEVIATION variables of the linear model.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .linear_model import StateSpaceSizes, square_matrix

__all__ = ["SlidingDesign", "validate_beta", "u_eq"]


def validate_beta(beta, m: int, name: str = "beta") -> np.ndarray:
    """Return beta as an (m, m) float array; ValueError if not finite or not Schur."""
    b = square_matrix(name, beta, m)
    rho = float(np.max(np.abs(np.linalg.eigvals(b)))) if m else 0.0
    if not rho < 1.0:
        raise ValueError(
            f"{name} must have all eigenvalues strictly inside the unit circle, "
            f"got spectral radius {rho:.6g} for {name}={b.tolist()}")
    return b


@dataclass
class SlidingDesign(StateSpaceSizes):
    """G, H~, beta, K, L, A_eq of the second-order DSMC for a relative-degree-one model.

    Parameters
    ----------
    A, B, C : deviation model matrices (n x n, n x m, m x n), square in the I/O (p = m).
    beta : (m, m) matrix or length-m diagonal, eigenvalues inside the unit circle.
    require_stable_zero_dynamics : raise if ``A + B K`` is not Schur (non-minimum-phase model).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    beta: np.ndarray
    require_stable_zero_dynamics: bool = True

    def __post_init__(self) -> None:
        self.A = np.asarray(self.A, dtype=float)
        self.B = np.asarray(self.B, dtype=float)
        self.C = np.asarray(self.C, dtype=float)
        n, m = self.B.shape
        if self.C.shape != (m, n):
            raise ValueError(
                f"SlidingDesign needs as many outputs as inputs: C has shape {self.C.shape}, expected {(m, n)}")
        self.beta = validate_beta(self.beta, m)
        self.G = self.C.copy()
        self.H_tilde = np.eye(m)
        GB = self.G @ self.B
        cond = np.linalg.cond(GB)
        if not np.isfinite(cond) or cond > 1e12:
            raise ValueError(
                "relative degree one required: G B = C B is singular (cond = "
                f"{cond:.3g}, CB = {GB.tolist()}); outputs of higher relative degree are not supported")
        self.GB = GB
        self.GB_inv = np.linalg.inv(GB)
        self.GA_bG = self.G @ self.A + self.beta @ self.G          # (GA + beta G)
        self.K = -self.GB_inv @ self.GA_bG                          # Eq. 11
        self.L = self.GB_inv @ (np.eye(m) + self.beta) @ self.H_tilde
        self.A_cl = self.A + self.B @ self.K
        self.A_eq = np.block([[self.A_cl, self.B @ self.L],
                              [np.zeros((m, n)), np.eye(m)]])       # Eq. 16
        self.rho_cl = float(np.max(np.abs(np.linalg.eigvals(self.A_cl))))
        if self.require_stable_zero_dynamics and not self.rho_cl < 1.0:
            raise ValueError(
                f"A + B K is not stable (spectral radius {self.rho_cl:.6g}): the model is not minimum "
                "phase, the DSMC/PSSC terminal law would be unstable")
        # steady state reached by the terminal law for a constant y~: x_s = Mx y~, u_s = Mu y~
        self.Mx = np.linalg.solve(np.eye(n) - self.A_cl, self.B @ self.L)
        self.Mu = self.K @ self.Mx + self.L

    def s(self, x, y_tilde) -> np.ndarray:
        """First-order sliding variable s = G x - H~ y~ (Eq. 8)."""
        return self.G @ np.asarray(x, float) - self.H_tilde @ np.asarray(y_tilde, float)

    def xi(self, x, u, y_tilde) -> np.ndarray:
        """xi(k) = s(k+1) + beta s(k) with x(k+1) = A x + B u (Eq. 12)."""
        x = np.asarray(x, float)
        x1 = self.A @ x + self.B @ np.asarray(u, float)
        return self.s(x1, y_tilde) + self.beta @ self.s(x, y_tilde)

    def u_eq(self, x, H_k, H_k1=None) -> np.ndarray:
        """Equivalent control of Eq. 7; for relative degree one H(k) = y_d(k), H(k+1) = y_d(k+1).

        ``H_k1`` defaults to ``H_k`` (constant reference), which gives Eq. 10-11.
        """
        H_k = np.asarray(H_k, float)
        H_k1 = H_k if H_k1 is None else np.asarray(H_k1, float)
        return -self.GB_inv @ (self.GA_bG @ np.asarray(x, float) - (H_k1 + self.beta @ H_k))


def u_eq(A, B, C, beta, x, H_k, H_k1=None) -> np.ndarray:
    """Functional form of Eq. 7 (builds a SlidingDesign; use the class in loops)."""
    return SlidingDesign(A, B, C, beta, require_stable_zero_dynamics=False).u_eq(x, H_k, H_k1)
