"""Combustion of one RCCI cycle, the mixin :class:`Combustion` of :class:`~fmu_plant.engine.RCCIEngineModel`:
start of combustion from the modified Livengood-Wu knock integral on the motored trace, the Wiebe burn
(duration, CA50, combustion efficiency) and the fired trace from SOC (Picard sweeps on gamma and the
Woschni wall heat).  Equations: ``fmu_plant/MODEL.md``."""
from __future__ import annotations

import math

import numpy as np


class Combustion:
    """SOC, Wiebe burn and fired trace of :class:`~fmu_plant.engine.RCCIEngineModel` (its geometry,
    ``params`` and the thermodynamics ``gamma``, ``_solve_p``, ``_wall_heat``)."""

    def _start_of_combustion(self, p_mot, T_mot, SOI, FQ, phi, lnth):
        """SOC from the modified Livengood-Wu knock integral on the motored trace, from SOI on:
        (ignited, SOC [CAD]); theta_soc_late if it does not ignite.  The integral runs from the node js
        before theta_start (0 there), the rate interpolated linearly between nodes."""
        prm, th = self.params, self.theta
        lnA = self.lnA_base + prm.k_SOI * (1.0 - (prm.SOI_ref + prm.SOI_off) / (SOI + prm.SOI_off)) \
            - prm.k_phi * math.log(max(phi, 1e-3) / prm.phi_ref)
        il = self.i_late + 1
        th_start = max(prm.theta_ivc, -SOI)
        js = min(int((th_start - prm.theta_ivc) / self.dth), il - 2)
        # integrand 1/(6 N tau) per CAD, evaluated in log form (no overflow)
        lnrate = self.n_p_lnp_fac * np.log(p_mot[js:il]) - prm.E_ign / T_mot[js:il] \
            - (lnA + self.ln6N_patm)
        rate = np.exp(np.minimum(lnrate, 50.0))
        KI = rate.cumsum()
        KI -= 0.5 * (rate + rate[0])          # trapezoidal cumulative integral from node js
        KI *= self.dth
        fs = (th_start - th[js]) / self.dth
        KI_start = KI[0] + fs * (KI[1] - KI[0])
        target = KI_start + math.exp(lnth)
        ignited = (FQ > 0.0) and (KI[-1] >= target)
        if ignited:
            j = int(np.searchsorted(KI, target))
            j = min(max(j, 1), len(KI) - 1)
            f = (target - KI[j - 1]) / max(KI[j] - KI[j - 1], 1e-300)
            SOC = float(th[js + j - 1] + f * self.dth)
            SOC = max(SOC, th_start)
        else:
            SOC = float(prm.theta_soc_late)
        return ignited, SOC

    def _wiebe(self, SOC, T_soc, phi, deta):
        """Burn duration [CAD], CA50 [CAD aTDC] and combustion efficiency of the Wiebe burn from SOC."""
        prm = self.params
        phil = max(phi, 1e-3)
        dur = prm.dur_ref * math.exp(prm.E_dur * (1.0 / T_soc - 1.0 / prm.T_dur_ref)
                                     - prm.k_dur_phi * math.log(phil / prm.phi_ref))
        dur = min(dur, 1000.0)
        CA50 = SOC + self.frac50 * dur
        eta_c = prm.eta_max * phi ** 2 / (phi ** 2 + prm.phi_eta ** 2) * (1.0 + deta)
        if phi > 1.0:
            eta_c /= phi          # rich: oxygen-limited, at most 1/phi can burn
        eta_c = min(max(eta_c, 0.0), 1.0)
        return dur, CA50, eta_c

    def _fired(self, j0, SOC, dur, CA50, Qtot, mR, T_ivc, p_mot, T_mot, dQw_mot):
        """The fired trace from node j0 (Wiebe burn releasing Qtot [J], Picard sweeps on gamma and wall
        heat): burned fraction, work [J], wall heat [J], p [Pa], T [K] and gamma at EVO, p_max [Pa],
        T_max [K] and the trace from node j0 (p, T, xb, dQc, dQw, gamma)."""
        prm, th, V = self.params, self.theta, self.V
        z = np.maximum(th[j0:] - SOC, 0.0) * (1.0 / dur)
        xb = -np.expm1(-prm.wiebe_a * z ** (prm.wiebe_m + 1.0))
        # late-phasing quench: the burn freezes for very late phasing
        q = 1.0 / (1.0 + math.exp(min((CA50 - prm.theta_quench) / prm.w_quench, 50.0)))
        xb *= q
        bf = float(xb[-1])
        dQc = Qtot * (xb[1:] - xb[:-1])
        pmot_s = p_mot[j0:]
        gam = self.gamma(0.5 * (T_mot[j0:-1] + T_mot[j0 + 1:]))
        dQw = dQw_mot[j0:]
        p0 = float(p_mot[j0])
        Vs = V[j0:]
        inv_mR = 1.0 / mR
        for it in range(self.N_PICARD_FIRE):
            pp, dQw = self._solve_fired_p(p0, gam, dQc, dQw, mR, j0)
            TT = pp * Vs * inv_mR
            if it < self.N_PICARD_FIRE - 1:
                gam = self.gamma(0.5 * (TT[:-1] + TT[1:]))
                dQw = self._wall_heat(pp, TT, pmot_s, T_ivc, j0)
        # work: motored part up to node j0 + fired part from j0
        Wm = float(np.dot(0.5 * (p_mot[:j0] + p_mot[1:j0 + 1]), self.dV[:j0]))
        Wf = float(np.dot(0.5 * (pp[:-1] + pp[1:]), self.dV[j0:]))
        Q_wall = float(dQw_mot[:j0].sum() + dQw.sum())
        return (bf, Wm + Wf, Q_wall, float(pp[-1]), float(TT[-1]), float(gam[-1]), float(pp.max()),
                float(TT.max()), (pp, TT, xb, dQc, dQw, gam))

    def _solve_fired_p(self, p0, gam, dQc, dQw, mR, j0):
        """p [Pa] at nodes j0..n of the fired trace (:meth:`_solve_p` with the net heat input dQc - dQw [J]),
        with the wall heat of an interval at most the gas's sensible energy above the wall temperature at the
        interval's start, m c_v (T - T_wall) = (p V - m R T_wall) / (gamma - 1) (MODEL.md §3); none if the gas
        is colder.  Returns (p, the wall heat per interval [J])."""
        pp = self._solve_p(p0, gam, dQc - dQw, j0)
        above_wall = (pp[:-1] * self.V[j0:-1] - mR * self.params.T_wall) / (gam - 1.0)
        if not np.any(dQw > np.maximum(above_wall, 0.0)):
            return pp, dQw
        # p[j+1] = a p[j] + c (dQc - dQw) interval by interval (the recurrence of _solve_p)
        a = np.exp(gam * self.dlnV[j0:])
        c = (gam - 1.0) * np.exp(gam * self.dlnVm1[j0:] - self.lnVm[j0:])
        dQw = dQw.copy()
        for j in range(len(dQw)):
            if dQw[j] > 0.0:
                dQw[j] = min(dQw[j], max((pp[j] * self.V[j0 + j] - mR * self.params.T_wall) / (gam[j] - 1.0), 0.0))
            pp[j + 1] = a[j] * pp[j] + c[j] * (dQc[j] - dQw[j])
        return pp, dQw

    def _unfired(self, p_mot, T_mot, dQw_mot):
        """What :meth:`_fired` returns for a cycle that does not burn: the motored trace's (no fired trace)."""
        W = float(np.dot(0.5 * (p_mot[:-1] + p_mot[1:]), self.dV))
        T_evo = float(T_mot[-1])
        return (0.0, W, float(dQw_mot.sum()), float(p_mot[-1]), T_evo, float(self.gamma(T_evo)),
                float(p_mot.max()), float(T_mot.max()), None)
