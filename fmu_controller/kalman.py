"""Kalman filter on the linear design model (deviation variables).

Model::

    x(k+1) = A x(k) + B u(k) + w(k),   w ~ N(0, Q)    (process noise: cyclic variability)
    y(k)   = C x(k) + v(k),            v ~ N(0, R)    (measurement noise on CA50, IMEP)

Offset-free mode (``offset_free=True``, off by default) augments the state with
an integrating OUTPUT disturbance ``d`` (one per measured output)::

    y(k) = C x(k) + d(k) + v(k),   d(k+1) = d(k) + w_d(k),  w_d ~ N(0, Qd)

so a constant model error (linearisation error, drifting operating point)
ends in ``d`` and the controllers track ``y_d - d`` with the model: the measured
output then has no steady-state error.  An output disturbance was chosen (not
an input one) because it leaves the input box and the terminal set exact.
The augmented pair is detectable iff ``A`` has no eigenvalue at 1.

Sequence per cycle (predictor/corrector, see controller.py for the timing)::

    correct(y(k))  ->  x(k|k)   = x(k|k-1) + M (y(k) - C x(k|k-1) - d(k|k-1))
    predict(u(k))  ->  x(k+1|k) = A x(k|k) + B u(k)          (u(k) = the input actually commanded)

``mode="steady"`` (default) uses the constant gain of the DARE solution
(cheapest); ``mode="time_varying"`` propagates P (P0 default: 10 Q).
"""
from __future__ import annotations

import math

import numpy as np
from scipy.linalg import solve_discrete_are

from .linear_model import LinearModel, square_matrix
from .settings import as_numbers

__all__ = ["KalmanFilter", "model_process_std", "process_covariance", "PHYSICAL_STATES", "PHYSICAL_PROCESS_STD"]


def _cov(name, v, size):
    """Symmetric (size, size) covariance from a matrix or a length-``size`` diagonal."""
    a = square_matrix(name, v, size)
    return 0.5 * (a + a.T)


class KalmanFilter:
    """Kalman filter estimating the full state (and optionally an output disturbance).

    Parameters
    ----------
    A, B, C : deviation model.
    Q : process-noise covariance (n x n or diagonal), units of x^2.
    R : measurement-noise covariance (p x p or diagonal), units of y^2; positive definite.
    offset_free : augment with an integrating output disturbance (default False).
    Qd : disturbance random-walk covariance (p x p or diagonal), used if offset_free.
    mode : "steady" (constant DARE gain) or "time_varying".
    P0 : initial prior covariance for mode="time_varying" (default 10 * blockdiag(Q, Qd)).
    """

    def __init__(self, A, B, C, Q, R, offset_free: bool = False, Qd=None, mode: str = "steady", P0=None):
        A = np.asarray(A, float)
        B = np.asarray(B, float)
        C = np.asarray(C, float)
        n, m = B.shape
        p = C.shape[0]
        Q = _cov("Q", Q, n)
        R = _cov("R", R, p)
        if np.any(np.linalg.eigvalsh(Q) < -1e-12):
            raise ValueError(f"Q must be positive semidefinite, got {Q.tolist()}")
        if np.any(np.linalg.eigvalsh(R) <= 0):
            raise ValueError(f"R must be positive definite, got {R.tolist()}")
        if mode not in ("steady", "time_varying"):
            raise ValueError(f"mode must be 'steady' or 'time_varying', got {mode!r}")
        self.n, self.m, self.p = n, m, p
        self.offset_free = bool(offset_free)
        self.mode = mode
        if self.offset_free:
            Qd = _cov("Qd", np.full(p, 1e-2) if Qd is None else Qd, p)
            if np.any(np.linalg.eigvalsh(Qd) <= 0):
                raise ValueError(f"Qd must be positive definite, got {Qd.tolist()}")
            if np.min(np.abs(np.linalg.eigvals(A) - 1.0)) < 1e-9:
                raise ValueError("offset-free filter: A has an eigenvalue at 1, the output disturbance "
                                 "is not detectable")
            Aa = np.block([[A, np.zeros((n, p))], [np.zeros((p, n)), np.eye(p)]])
            Ba = np.vstack([B, np.zeros((p, m))])
            Ca = np.hstack([C, np.eye(p)])
            Qa = np.block([[Q, np.zeros((n, p))], [np.zeros((p, n)), Qd]])
        else:
            Aa, Ba, Ca, Qa = A, B, C, Q
        self.A, self.B, self.C, self.Q, self.R = Aa, Ba, Ca, Qa, R
        na = Aa.shape[0]
        self.na = na
        try:
            Pss = solve_discrete_are(Aa.T, Ca.T, Qa, R)
        except Exception as exc:
            raise ValueError(f"Kalman filter: the DARE has no stabilising solution ({exc}); "
                             "is (A, C) detectable?") from None
        self.P_steady = 0.5 * (Pss + Pss.T)                           # prior covariance
        S = Ca @ self.P_steady @ Ca.T + R
        self.M_steady = self.P_steady @ Ca.T @ np.linalg.inv(S)      # measurement-update gain
        self.P_post_steady = (np.eye(na) - self.M_steady @ Ca) @ self.P_steady
        self._P0 = 10.0 * Qa if P0 is None else _cov("P0", P0, na)
        self._AB = np.asfortranarray(np.hstack([Aa, Ba]))   # predict: x(k+1|k) = [A B] [x(k|k); u(k)]
        self._xu = np.zeros(na + m)
        self.reset()

    def reset(self, x=None) -> None:
        """Prior x(0|-1) = x (default 0 = operating point), P = P0 (time-varying mode)."""
        if not hasattr(self, "x_prior"):
            self.x_prior = np.zeros(self.na)   # persistent buffer (updated in place)
        self.x_prior[:] = 0.0
        if x is not None:
            self.x_prior[:len(x)] = np.asarray(x, float)
        self.x_post = self.x_prior.copy()
        self.P = self._P0.copy() if self.mode == "time_varying" else self.P_steady.copy()

    def get_state(self) -> dict:
        """Prior x(k+1|k), posterior x(k|k) and covariance P (augmented), as plain lists."""
        return {"x_prior": self.x_prior.tolist(), "x_post": self.x_post.tolist(), "P": self.P.tolist()}

    def set_state(self, state: dict) -> None:
        """Restore :meth:`get_state`'s result (ValueError on a wrong size, nothing changed); the
        prior is written in place (it may be a view into a caller's buffer, see controller.py)."""
        x_prior, x_post, P = self.check_state(state)
        self.x_prior[:] = x_prior
        self.x_post = x_post
        self.P = P

    def check_state(self, state: dict):
        """(x_prior, x_post, P) arrays of a :meth:`get_state` result, or ValueError."""
        na = self.na
        x_prior = np.array(state["x_prior"], dtype=float)
        x_post = np.array(state["x_post"], dtype=float)
        P = np.array(state["P"], dtype=float)
        if x_prior.shape != (na,) or x_post.shape != (na,) or P.shape != (na, na):
            raise ValueError(f"Kalman state sizes x_prior {x_prior.shape}, x_post {x_post.shape}, P {P.shape}: "
                             f"expected ({na},), ({na},), ({na}, {na})")
        return x_prior, x_post, P

    def correct(self, y) -> np.ndarray:
        """Measurement update with y(k) (deviation); returns the posterior x(k|k) (augmented)."""
        if self.mode == "steady":
            self.x_post = self.x_prior + self.M_steady @ (y - self.C @ self.x_prior)
        else:
            P, C = self.P, self.C
            S = C @ P @ C.T + self.R
            Mk = np.linalg.solve(S, C @ P).T
            self.x_post = self.x_prior + Mk @ (y - C @ self.x_prior)
            I_MC = np.eye(self.na) - Mk @ C
            self.P = I_MC @ P @ I_MC.T + Mk @ self.R @ Mk.T          # Joseph form
        return self.x_post

    def skip_correct(self) -> np.ndarray:
        """No (valid) measurement: the posterior is the prior."""
        self.x_post = self.x_prior.copy()
        return self.x_post

    def predict(self, u) -> np.ndarray:
        """Time update with the commanded input u(k) (deviation); returns x(k+1|k) (updated in place)."""
        xu = self._xu
        xu[:self.na] = self.x_post
        xu[self.na:] = u
        self._AB.dot(xu, out=self.x_prior)
        if self.mode == "time_varying":
            self.P = self.A @ self.P @ self.A.T + self.Q
        return self.x_prior

    @property
    def x(self) -> np.ndarray:
        """State part of the posterior estimate."""
        return self.x_post[:self.n]

    @property
    def d(self) -> np.ndarray:
        """Output-disturbance estimate (zeros when offset_free is off)."""
        return self.x_post[self.n:] if self.offset_free else np.zeros(self.p)


#: the physical states of our design model and their default process noise per cycle [CAD, K, kPa, kPa]
PHYSICAL_STATES = ("CA50", "T_soc", "P_soc", "IMEP")
PHYSICAL_PROCESS_STD = (0.0, 5.0, 20.0, 0.0)


def model_process_std(model: LinearModel) -> tuple:
    """The filter's default process noise per state: the model's own ``process_std`` if it carries one,
    else :data:`PHYSICAL_PROCESS_STD` for a model of the :data:`PHYSICAL_STATES` (a positional model, none
    of its states named so and not ``physical_states: false``, is taken in that order); ValueError otherwise
    (defaults by position would be another state's)."""
    if "process_std" in model.meta:
        pstd = as_numbers("process_std", model.meta["process_std"])
        if len(pstd) != model.n or not all(math.isfinite(x) and x >= 0 for x in pstd):
            raise ValueError(f"the model's process_std needs {model.n} finite values >= 0 (one per state "
                             f"{model.states}), got {model.meta['process_std']!r}")
        return pstd
    positional = not set(model.states) & set(PHYSICAL_STATES) and model.meta.get("physical_states") is not False
    if tuple(model.states) == PHYSICAL_STATES or (positional and model.n == len(PHYSICAL_STATES)):
        return PHYSICAL_PROCESS_STD
    raise ValueError(f"the model's states {model.states} are not {list(PHYSICAL_STATES)} and it carries no "
                     "process_std: give process_std (one value per state)")


def process_covariance(C, state_std, output_std) -> np.ndarray:
    """Q = diag(state_std^2) + C' diag(output_std^2) C: process noise per state plus noise entering
    through each output (cyclic variability of CA50 and IMEP; with C a state selection this is
    the variance of those states)."""
    C = np.asarray(C, float)
    return np.diag(np.asarray(state_std, float) ** 2) + C.T @ np.diag(np.asarray(output_std, float) ** 2) @ C
