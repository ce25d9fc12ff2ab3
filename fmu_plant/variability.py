"""Cyclic variability and measurement noise of the RCCI engine model: :class:`Variability` (the requested
open-loop standard deviations) and the mixin :class:`CyclicVariability` of
:class:`~fmu_plant.engine.RCCIEngineModel`, which turns them into physical perturbations of each cycle
(T_ivc, the knock-integral threshold, the combustion efficiency; ``fmu_plant/MODEL.md``) and draws them."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .parameters import FQ0, SOI0, check_finite

__all__ = ["Variability", "CyclicVariability"]


@dataclass(frozen=True)
class Variability:
    """Cyclic variability (inside the physics) and measurement noise."""
    cv_CA50: float = 0.0     # [CAD] target open-loop std dev of CA50_true
    cv_IMEP: float = 0.0     # [kPa] target open-loop std dev of IMEP_true
    noise_CA50: float = 0.0  # [CAD] additive measurement-noise std dev
    noise_IMEP: float = 0.0  # [kPa] additive measurement-noise std dev
    seed: int = 0

    def validate(self) -> None:
        check_finite("cv_CA50", self.cv_CA50, "CAD", nonneg=True)
        check_finite("cv_IMEP", self.cv_IMEP, "kPa", nonneg=True)
        check_finite("noise_CA50", self.noise_CA50, "CAD", nonneg=True)
        check_finite("noise_IMEP", self.noise_IMEP, "kPa", nonneg=True)
        s = self.seed
        if isinstance(s, bool) or not isinstance(s, (int, np.integer)) or s < 0:
            raise ValueError(f"seed = {s!r}: must be an integer >= 0")


class CyclicVariability:
    """The variability of :class:`~fmu_plant.engine.RCCIEngineModel` (its ``variability``, ``params``,
    ``_rng``, ``_cycle`` and ``_fixed_point``): amplitudes ``sigma_*`` calibrated once, five normal draws
    per cycle."""

    def _draw(self):
        z = self._rng.standard_normal(5)
        eps = (self.sigma_Tivc * float(z[0]), self.sigma_lnth * float(z[1]),
               self.sigma_eta * float(z[2]))
        return eps, float(z[3]), float(z[4])

    def _calibrate_variability(self) -> None:
        """Set the physical perturbation amplitudes from the requested open-loop
        std devs using linearised sensitivities at the nominal point."""
        v = self.variability
        if v.cv_CA50 == 0.0 and v.cv_IMEP == 0.0:
            return
        ss = self._fixed_point(SOI0, FQ0)
        Tr = ss["T_res"]
        d = (1.0, 0.02, 0.01)
        S = []
        for i in range(3):
            e_p = [0.0, 0.0, 0.0]
            e_m = [0.0, 0.0, 0.0]
            e_p[i], e_m[i] = d[i], -d[i]
            rp, rm = self._cycle(Tr, SOI0, FQ0, tuple(e_p)), self._cycle(Tr, SOI0, FQ0, tuple(e_m))
            S.append(((rp["CA50_true"] - rm["CA50_true"]) / (2 * d[i]),
                      (rp["IMEP_true"] - rm["IMEP_true"]) / (2 * d[i])))
        if ss["misfire"] or abs(S[0][0]) < 0.05 or abs(S[1][0]) < 1.0 or abs(S[2][1]) < 50.0:
            # nominal point misfires under these conditions: use the default-
            # condition sensitivities (documented in MODEL.md)
            S = [(-0.53, -0.23), (10.2, 1.05), (0.0, 552.0)]
        share = self.params.cv_share_Tivc
        sc_T, sc_th, sc_eta = S
        self.sigma_Tivc = math.sqrt(share) * v.cv_CA50 / max(abs(sc_T[0]), 1e-9)
        self.sigma_lnth = math.sqrt(1.0 - share) * v.cv_CA50 / max(abs(sc_th[0]), 1e-9)
        var_I = (sc_T[1] * self.sigma_Tivc) ** 2 + (sc_th[1] * self.sigma_lnth) ** 2
        rest = v.cv_IMEP ** 2 - var_I
        self.sigma_eta = math.sqrt(rest) / max(abs(sc_eta[1]), 1e-9) if rest > 0 else 0.0
