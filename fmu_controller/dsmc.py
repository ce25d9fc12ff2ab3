"""Second-order discrete sliding-mode control (paper Eq. 7) in absolute units, saturated.

    u(k) = u0 + sat_[u_min, u_max]( u_eq(x(k) - x0, H(k) - y0, H(k+1) - y0) )

with ``u_eq`` of Eq. 7 (``sliding.SlidingDesign.u_eq``), ``H(k) = y_d(k)`` for
relative degree one, and ``y0 = C x0`` the output at the operating point.

Timing (controller.py): the command ``u(k)`` computed with the measurement
``y(k)`` decides ``y(k+1)``, so ``H(k+1) = y_d(k+1)`` is the target the
command is for and ``H(k) = y_d(k)`` the target of the cycle just measured.
Without preview (``preview = 0``) both are taken as ``y_d(k+1)``: the error
is measured against the new target, ``e(k+1) = -beta (y(k) - y_d(k+1))``, and
a target step is approached at the sliding rate.  With preview (``>= 1``)
Eq. 7 is used as printed: ``H(k) = y_d(k)``, so ``e(k+1) = -beta e(k)`` on
the model, a step in ``y_d`` is followed in the cycle it happens (dead-beat
in the step, the sliding rate only for the error already present).  The
per-cycle vector is ``u_eq = K x + (GB)^-1 (I + beta) y_d(k+1) + (GB)^-1
beta delta``, ``delta = y_d(k) - y_d(k+1)`` (:meth:`DSMC.add_preview`).
Saturation is a plain clip to the input box: the DSMC itself ignores
constraints (that is what the PSSC adds).
"""
from __future__ import annotations

import numpy as np

from .linear_model import LinearModel
from .sliding import SlidingDesign

__all__ = ["DSMC"]


class DSMC:
    """Saturated second-order DSMC.

    Parameters
    ----------
    model : LinearModel (deviation model + operating point).
    beta : (m, m) or length-m diagonal, eigenvalues inside the unit circle.
    u_min, u_max : absolute input bounds (length m), u_min <= u_max.
    """

    def __init__(self, model: LinearModel, beta, u_min, u_max, design: SlidingDesign | None = None):
        self.model = model
        self.design = design if design is not None else SlidingDesign(model.A, model.B, model.C, beta)
        m = model.m
        self.u_min = np.asarray(u_min, float).reshape(m)
        self.u_max = np.asarray(u_max, float).reshape(m)
        if not (np.all(np.isfinite(self.u_min)) and np.all(np.isfinite(self.u_max))):
            raise ValueError(f"DSMC input bounds must be finite, got u_min={self.u_min}, u_max={self.u_max}")
        if np.any(self.u_min > self.u_max):
            raise ValueError(f"DSMC: u_min > u_max ({self.u_min} > {self.u_max})")
        d = self.design
        # u_dev = K x_dev + Hk_gain H_k_dev + Hk1_gain H_k1_dev
        self._K = d.K
        self._Gk1 = d.GB_inv
        self._Gk = d.GB_inv @ d.beta
        self._x0 = model.x0
        self._u0 = model.u0
        self._y0 = model.y0
        #: per-cycle law vector u_eq = vector_map [x_dev; y_d_dev] + vector_offset (H(k) = H(k+1) = y_d), the
        #: affine form the controller fuses with the filter correction (as the PSSC's)
        self.vector_map = np.hstack([self._K, self._Gk + self._Gk1])
        self.vector_offset = np.zeros(m)
        #: the preview part: u_eq += preview_map delta, delta = H(k) - H(k+1)
        self.preview_map = self._Gk
        self.nd = m
        self._v = np.zeros(m)

    def bind_vectors(self, v) -> None:
        """Keep the per-cycle vector u_eq in ``v`` from now on (e.g. a slice of the controller's fused
        buffer); the current contents are copied."""
        v[:] = self._v
        self._v = v

    @property
    def vector(self) -> np.ndarray:
        """The per-cycle vector u_eq (deviation; the buffer given to :meth:`bind_vectors`, a view): the
        unsaturated command :meth:`load_vectors` and :meth:`add_preview` wrote."""
        return self._v

    def load_vectors(self, x_dev, y_d_dev, delta=None) -> None:
        """Per-cycle vector (the counterpart of :meth:`PSSC.load_vectors <fmu_controller.pssc.PSSC.load_vectors>`):
        unsaturated u_eq towards y_d = H(k+1) into :attr:`vector`; ``delta`` = H(k) - H(k+1) (None: H(k) = H(k+1))."""
        self._v[:] = self.u_eq_dev(x_dev, y_d_dev)
        if delta is not None:
            self.add_preview(delta)

    def add_preview(self, delta) -> None:
        """Add Eq. 7's H(k) part, ``(GB)^-1 beta (H(k) - H(k+1))``, to the vector in place."""
        self._v += self.preview_map @ delta

    def u_eq_dev(self, x_dev, H_k_dev, H_k1_dev=None) -> np.ndarray:
        """Unsaturated Eq. 7 in deviation variables."""
        if H_k1_dev is None:
            H_k1_dev = H_k_dev
        return self._K @ x_dev + self._Gk @ H_k_dev + self._Gk1 @ H_k1_dev

    def control(self, x, y_d, y_d_next=None) -> tuple[np.ndarray, bool]:
        """Absolute command for absolute state ``x`` and targets ``y_d(k)``, ``y_d(k+1)``.

        Returns ``(u, saturated)``.
        """
        y_d = np.asarray(y_d, float)
        yn = y_d if y_d_next is None else np.asarray(y_d_next, float)
        u = self._u0 + self.u_eq_dev(np.asarray(x, float) - self._x0, y_d - self._y0, yn - self._y0)
        uc = np.clip(u, self.u_min, self.u_max)
        return uc, bool(np.any(uc != u))
