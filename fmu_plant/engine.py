"""Physics-based, crank-angle-resolved, cycle-by-cycle RCCI engine model.

One call of :meth:`RCCIEngineModel.step` simulates one closed engine cycle
(IVC -> EVO) of one cylinder of a GM 2.0 L engine run in RCCI mode
(port-injected iso-octane + direct-injected n-heptane):

1. IVC state: fresh charge mixed with the previous cycle's residual gas
   (this residual coupling is the cycle-to-cycle dynamics).
2. Single-zone compression with Woschni wall heat transfer and T-dependent
   specific-heat ratio, solved on a fixed 1-CAD grid in closed (vectorised) form.
3. SOC from a modified Livengood-Wu knock integral with an Arrhenius ignition
   delay whose pre-factor depends on PR, equivalence ratio and SOI.
4. Wiebe heat release from SOC, burn duration a function of (T_soc, phi).
5. Expansion to EVO, isentropic blowdown -> residual temperature T_res.
6. IMEP from the closed-cycle p-dV integral; CA50 from the Wiebe profile.

Every equation and parameter value is documented in ``fmu_plant/MODEL.md``.
Plain Python + numpy, no FMI code here.  The model's inputs, parameters and result record are in
:mod:`fmu_plant.parameters`, the combustion (steps 3-4) in :mod:`fmu_plant.combustion`, the cyclic
variability in :mod:`fmu_plant.variability`; all public names are importable from here.

Numerical method (speed): on a fixed grid with per-interval constant gamma the
first law  dp = (gamma-1)/V dQ - gamma p/V dV  is integrated exactly over each
interval for a given interval heat input, which gives the linear recurrence
p[j+1] = a[j] p[j] + b[j].  Its solution is a cumulative product/sum, i.e. a
handful of numpy array operations.  The state-dependent terms (gamma(T),
Woschni heat loss) are evaluated on the previous iterate (Picard iteration,
fixed number of sweeps, so the cycle map is a smooth function of its inputs).
"""
from __future__ import annotations

import math

import numpy as np

from .combustion import Combustion
from .parameters import (AFR_ST_HEP, AFR_ST_ISO, CA50_MISFIRE, FQ0, FQ_LIMITS, LHV_HEP, LHV_ISO, R_GAS, SOI0,
                         SOI_LIMITS, CycleResult, EngineParameters, OperatingConditions, check_finite, cycle_period)
from .variability import CyclicVariability, Variability

__all__ = [
    "SOI0", "FQ0", "SOI_LIMITS", "FQ_LIMITS", "CA50_MISFIRE",
    "OperatingConditions", "Variability", "EngineParameters", "CycleResult",
    "RCCIEngineModel", "cycle_period",
]


class RCCIEngineModel(Combustion, CyclicVariability):
    """Cycle-by-cycle RCCI engine (one representative cylinder): geometry, thermodynamics (exact per-interval
    first law, Woschni wall heat, the motored trace), the cycle map and the public API; the combustion is
    the mixin of combustion.py, the cyclic variability that of variability.py.  Inputs, parameters and the
    result record: parameters.py."""

    N_PICARD_MOT = 2   # Picard sweeps for the motored (compression) trace
    N_PICARD_FIRE = 3  # Picard sweeps for the fired trace
    MOT_DEG = 8        # Chebyshev degree of the motored-trace table in T_ivc

    def __init__(self, conditions: OperatingConditions = OperatingConditions(),
                 variability: Variability = Variability(),
                 params: EngineParameters | None = None) -> None:
        if not isinstance(conditions, OperatingConditions):
            raise ValueError(f"conditions = {conditions!r}: must be OperatingConditions")
        if not isinstance(variability, Variability):
            raise ValueError(f"variability = {variability!r}: must be Variability")
        conditions.validate()
        variability.validate()
        self.conditions = conditions
        self.variability = variability
        self.params = params if params is not None else EngineParameters()
        self._precompute()
        # variability amplitudes (std devs of the physical perturbations)
        self.sigma_Tivc = 0.0   # [K]
        self.sigma_lnth = 0.0   # [-] ln of knock-integral threshold
        self.sigma_eta = 0.0    # [-] relative combustion-efficiency perturbation
        self._calibrate_variability()
        self.cycle = 0
        self._rng = np.random.default_rng(variability.seed)
        self.reset(SOI0, FQ0)

    # ------------------------------------------------------------------ setup
    def _precompute(self) -> None:
        p, c = self.params, self.conditions
        a = p.stroke / 2.0
        self.A_p = math.pi * p.bore ** 2 / 4.0
        self.V_d = self.A_p * p.stroke
        self.V_c = self.V_d / (p.CR - 1.0)
        n = int(round((p.theta_evo - p.theta_ivc) / p.dtheta))
        th = p.theta_ivc + p.dtheta * np.arange(n + 1)
        self.theta = th
        self.dth = p.dtheta

        def vol(t):
            r = np.radians(t)
            s = a * np.cos(r) + np.sqrt(p.rod ** 2 - (a * np.sin(r)) ** 2)
            return self.V_c + self.A_p * (p.rod + a - s)

        V = vol(th)
        Vm = vol(0.5 * (th[:-1] + th[1:]))
        self.V = V
        self.lnV = np.log(V)
        self.lnV1 = self.lnV[1:]
        self.lnVm = np.log(Vm)
        self.dlnV = self.lnV[:-1] - self.lnV[1:]         # ln(V_j / V_j+1)
        self.dlnVm1 = self.lnVm - self.lnV1               # ln(Vm_j / V_j+1)
        self.dV = V[1:] - V[:-1]
        # wall area at mid-interval: head + piston crown + liner
        self.Aw = 2.0 * self.A_p + 4.0 * Vm / p.bore
        self.dt = p.dtheta / (6.0 * c.N_e)                 # [s] per grid step
        self.Sp = 2.0 * p.stroke * c.N_e / 60.0            # [m/s] mean piston speed
        self.V_ivc = float(V[0])
        self.CR_eff = float(V[0] / V.min())
        self.i_late = int(np.searchsorted(th, p.theta_soc_late))
        # fuel properties
        x_p = c.PR / 100.0
        self.LHV = x_p * LHV_ISO + (1.0 - x_p) * LHV_HEP
        self.AFR_st = x_p * AFR_ST_ISO + (1.0 - x_p) * AFR_ST_HEP
        # Woschni constants
        self.h_pref = p.C_wht * 3.26 * p.bore ** -0.2
        self.C1 = 2.28
        self.C2 = 3.24e-3 / 6.0
        self.P_ivc = c.P_in * 1e3   # [Pa]; no ram/throttling correction [est]
        wa, wm1 = p.wiebe_a, p.wiebe_m + 1.0
        self.frac50 = (math.log(2.0) / wa) ** (1.0 / wm1)
        self._g1 = p.gamma1
        self._g300 = p.gamma0 + 300.0 * p.gamma1
        self.ln_hA = np.log(self.h_pref * 1e-3 ** 0.8 * self.Aw * self.dt)
        self.P_exh_Pa = p.P_exh * 1e3
        self.lnA_base = math.log(p.A0) + p.k_PR * (c.PR - p.PR_ref)
        self.n_p_lnp_fac = p.n_p
        # ln(6 N) + n ln(101325): converts P[Pa] to atm inside the log
        self.ln6N_patm = math.log(6.0 * c.N_e) + p.n_p * math.log(101325.0)
        self._build_motored_table()

    # --------------------------------------------------------------- physics
    def gamma(self, T):
        """Specific-heat ratio of the charge at temperature ``T`` [K] (scalar or array): the linear fit
        gamma0 - gamma1 (T - 300 K) of MODEL.md, floored at 1.2 (reached only above ~2900 K)."""
        return np.maximum(self._g300 - self._g1 * T, 1.2)

    def _solve_p(self, p0, gam, dQ, j0=0):
        """Exact per-interval solution of the first law from node j0 for given
        interval net heat input dQ [J] and per-interval gamma (arrays over the
        intervals j0..n-1): returns p [Pa] at nodes j0..n.

        p[j+1] = p[j] (V[j]/V[j+1])^g + (g-1) Vm^(g-1) dQ / V[j+1]^g
        solved as p = P (p0 + cumsum(b/P)), P = cumprod((V[j]/V[j+1])^g)."""
        P = np.exp(gam * self.dlnV[j0:]).cumprod()
        b_over_P = (gam - 1.0) * dQ * np.exp(gam * self.dlnVm1[j0:] - self.lnVm[j0:]) / P
        s = b_over_P.cumsum()
        s += p0
        s *= P
        return np.concatenate(((p0,), s))

    def _wall_heat(self, pp, TT, p_mot, T_ivc, j0=0):
        """Woschni heat loss per interval [J] on a given (p [Pa], T [K]) trace
        (nodes j0..n); p_mot is the motored pressure on the same nodes."""
        pm = 0.5 * (pp[:-1] + pp[1:])
        Tm = 0.5 * (TT[:-1] + TT[1:])
        pmm = 0.5 * (p_mot[:-1] + p_mot[1:])
        w = self.C1 * self.Sp + self.C2 * self.V_d * T_ivc / (self.P_ivc * self.V_ivc) \
            * np.maximum(pm - pmm, 0.0)
        # h = C B^-0.2 p[kPa]^0.8 T^-0.55 w^0.8, evaluated in log form
        lnh = 0.8 * np.log(pm * w) - 0.55 * np.log(Tm)
        return np.exp(lnh + self.ln_hA[j0:]) * (Tm - self.params.T_wall)

    def _ivc_state(self, T_res_prev, dT):
        p = self.params
        T_ivc = (1.0 - p.X_r) * self.conditions.T_in + p.X_r * T_res_prev + dT
        T_ivc = max(T_ivc, 150.0)
        m = self.P_ivc * self.V_ivc / (R_GAS * T_ivc)
        return T_ivc, m

    def _motored_direct(self, T_ivc):
        """Motored closed cycle with Woschni heat loss (Picard sweeps)."""
        mR = self.P_ivc * self.V_ivc / T_ivc
        n_int = len(self.dV)
        p0 = self.P_ivc
        gam = np.full(n_int, self.gamma(T_ivc) - 0.02)
        pm = self._solve_p(p0, gam, np.zeros(n_int))
        Tm = pm * self.V / mR
        for _ in range(self.N_PICARD_MOT):
            gam = self.gamma(0.5 * (Tm[:-1] + Tm[1:]))
            dQw = self._wall_heat(pm, Tm, pm, T_ivc)
            pm = self._solve_p(p0, gam, -dQw)
            Tm = pm * self.V / mR
        return pm, Tm, dQw

    # far outside the calibrated range (fuzzed parameters) the exact pressure solution and the wall heat
    # overflow or take the log of a negative pressure: the result is then non-finite, which the FMU
    # refuses; numpy's RuntimeWarnings about it would only be noise
    @np.errstate(over="ignore", invalid="ignore", divide="ignore")
    def _build_motored_table(self) -> None:
        """The motored trace depends (for fixed operating conditions) only on
        T_ivc.  Tabulate it once per model instance as a Chebyshev polynomial
        in T_ivc at every crank-angle node (ln p) / interval (Q_wall).  The
        motored T = p V / (m R) at every node, so the table of ln T is that of
        ln p plus ln V minus that of ln(m R): one polynomial, ``_c_lnmR``."""
        p = self.params
        Tin = self.conditions.T_in
        lo = (1.0 - p.X_r) * Tin + p.X_r * 250.0 - 80.0
        hi = (1.0 - p.X_r) * Tin + p.X_r * 2600.0 + 80.0
        lo = max(lo, 150.0)
        deg = self.MOT_DEG
        k = np.arange(deg + 1)
        xk = np.cos(np.pi * (2 * k + 1) / (2 * (deg + 1)))      # Chebyshev nodes
        Tk = 0.5 * (lo + hi) + 0.5 * (hi - lo) * xk
        LP, QW = [], []
        for T in Tk:
            pm, Tm, dQw = self._motored_direct(float(T))
            LP.append(np.log(pm)); QW.append(dQw)
        V = np.polynomial.chebyshev.chebvander(xk, deg)        # (deg+1, deg+1)
        self._mot_lo, self._mot_hi = lo, hi
        self._cLP = self._chebyshev_coefficients(V, np.array(LP))   # shape (deg+1, n_nodes)
        self._cQW = self._chebyshev_coefficients(V, np.array(QW))
        self._c_lnmR = self._chebyshev_coefficients(V, np.log(self.P_ivc * self.V_ivc / Tk)).tolist()

    @staticmethod
    def _chebyshev_coefficients(vander, samples):
        """Chebyshev interpolation coefficients (rows) of the samples (rows, one per node) at the deg+1
        Chebyshev nodes of ``vander`` (chebvander's matrix there): the inverse of ``vander`` in closed form,
        the nodes' discrete orthogonality c_i = (2 - [i = 0]) / (deg + 1) sum_k T_i(x_k) f_k, summed over k in
        order (as engine.c does)."""
        n = vander.shape[0]
        weights = np.where(np.arange(n) > 0, 2.0, 1.0)[:, None] / n * vander.T   # [i, k]
        coefficients = np.zeros((n,) + samples.shape[1:])
        for k in range(n):
            coefficients += weights[:, k].reshape((n,) + (1,) * (samples.ndim - 1)) * samples[k]
        return coefficients

    def _motored(self, T_ivc):
        lo, hi = self._mot_lo, self._mot_hi
        if not (lo <= T_ivc <= hi):
            return self._motored_direct(T_ivc)
        x = (2.0 * T_ivc - lo - hi) / (hi - lo)
        # Chebyshev basis values (scalars) then one matrix-vector product each
        t = [1.0, x]
        for _ in range(self.MOT_DEG - 1):
            t.append(2.0 * x * t[-1] - t[-2])
        tv = np.array(t)
        lnmR = 0.0
        for tk, ck in zip(t, self._c_lnmR):
            lnmR += tk * ck
        p_mot = np.exp(tv @ self._cLP)
        return p_mot, p_mot * self.V * math.exp(-lnmR), tv @ self._cQW

    @np.errstate(over="ignore", invalid="ignore", divide="ignore")  # see _build_motored_table
    def _cycle(self, T_res_prev, SOI, FQ, eps=(0.0, 0.0, 0.0), want_trace=False):
        """Simulate one closed cycle. eps = (dT_ivc [K], ln threshold, rel. eta)."""
        prm, cond = self.params, self.conditions
        dT, lnth, deta = eps
        T_ivc, m = self._ivc_state(T_res_prev, dT)
        mf = FQ * 1e-6                                   # [kg]
        m_air = max(m * (1.0 - prm.X_r) - mf * cond.PR / 100.0, 1e-9)
        phi = mf * self.AFR_st / m_air
        th = self.theta
        p_mot, T_mot, dQw_mot = self._motored(T_ivc)    # motored trace with wall heat
        ignited, SOC = self._start_of_combustion(p_mot, T_mot, SOI, FQ, phi, lnth)
        jf = int((SOC - prm.theta_ivc) / self.dth)      # combustion starts in interval jf
        fr = (SOC - th[jf]) / self.dth
        T_soc = float(T_mot[jf] + fr * (T_mot[jf + 1] - T_mot[jf]))
        P_soc = float(p_mot[jf] + fr * (p_mot[jf + 1] - p_mot[jf])) * 1e-3
        dur, CA50, eta_c = self._wiebe(SOC, T_soc, phi, deta)
        if ignited and eta_c > 0.0:
            Qtot = eta_c * mf * self.LHV
            bf, W, Q_wall, p_evo, T_evo, g_e, p_max, T_max, fired = self._fired(
                jf, SOC, dur, CA50, Qtot, m * R_GAS, T_ivc, p_mot, T_mot, dQw_mot)
            Q_rel = Qtot * bf
        else:
            bf, W, Q_wall, p_evo, T_evo, g_e, p_max, T_max, fired = self._unfired(p_mot, T_mot, dQw_mot)
            Q_rel = 0.0
        comb_eff = eta_c * bf if ignited else 0.0
        misfire = (not ignited) or (comb_eff < prm.misfire_bf * prm.eta_max)
        if not ignited:
            CA50 = CA50_MISFIRE      # no combustion: documented placeholder
        CA50 = min(CA50, prm.theta_evo)

        # ---- IMEP, blowdown, residual ---------------------------------------
        IMEP = W / self.V_d * 1e-3
        T_bd = T_evo * (self.P_exh_Pa / p_evo) ** ((g_e - 1.0) / g_e)
        T_res = prm.T_wall + prm.kappa_exh * (T_bd - prm.T_wall)

        res = dict(
            CA50_true=float(CA50), IMEP_true=float(IMEP), T_soc=T_soc, P_soc=P_soc,
            SOC=SOC, misfire=bool(misfire), burned_fraction=bf,
            combustion_efficiency=float(comb_eff), Q_released=float(Q_rel),
            T_res=float(T_res), T_ivc=float(T_ivc), P_ivc=self.P_ivc * 1e-3,
            phi=float(phi), p_max=p_max * 1e-3, T_max=T_max,
            Q_wall=Q_wall, burn_duration=float(dur), ignited=bool(ignited),
            SOI=float(SOI), FQ=float(FQ))
        if want_trace:
            res["_trace"] = self._trace_arrays(jf, fired, p_mot, T_mot, dQw_mot, m)
        return res

    def _trace_arrays(self, j0, fired, p_mot, T_mot, dQw_mot, m):
        """The crank-angle resolved cycle (``trace``): the motored trace, the fired one from node j0."""
        th, V = self.theta, self.V
        n = len(th)
        P_full, T_full = p_mot.copy(), T_mot.copy()
        xb_full = np.zeros(n)
        dQc_full = np.zeros(n - 1)
        dQw_full = dQw_mot.copy()
        g_full = self.gamma(0.5 * (T_mot[:-1] + T_mot[1:]))
        if fired is not None:
            pp, TT, xb, dQc, dQw, gam = fired
            P_full[j0:], T_full[j0:], xb_full[j0:] = pp, TT, xb
            dQc_full[j0:], dQw_full[j0:], g_full[j0:] = dQc, dQw, gam
        return dict(
            theta=th.copy(), V=V.copy(), p=P_full * 1e-3, T=T_full, xb=xb_full,
            Q_cum=np.concatenate(((0.0,), np.cumsum(dQc_full))),
            Q_wall_cum=np.concatenate(((0.0,), np.cumsum(dQw_full))),
            gamma=g_full, p_motored=p_mot * 1e-3, T_motored=T_mot.copy(), mass=m)

    @staticmethod
    def _check_inputs(SOI, FQ) -> tuple[float, float]:
        check_finite("SOI", SOI, "CAD bTDC", lo=SOI_LIMITS[0], hi=SOI_LIMITS[1])
        check_finite("FQ", FQ, "mg/cycle", lo=FQ_LIMITS[0], hi=FQ_LIMITS[1])
        return float(SOI), float(FQ)

    def _fixed_point(self, SOI, FQ, T_res0=1150.0, tol=1e-7, maxit=200):
        Tr = T_res0
        r = None
        for _ in range(maxit):
            r = self._cycle(Tr, SOI, FQ)
            if abs(r["T_res"] - Tr) < tol:
                break
            Tr = r["T_res"]
        return r

    @staticmethod
    def _result(r, CA50=None, IMEP=None) -> CycleResult:
        r = {k: v for k, v in r.items() if not k.startswith("_")}
        return CycleResult(CA50=r["CA50_true"] if CA50 is None else CA50,
                           IMEP=r["IMEP_true"] if IMEP is None else IMEP, **r)

    def steady_state(self, SOI: float, FQ: float) -> CycleResult:
        """Noise-free fixed point of the cycle map (model state unchanged)."""
        SOI, FQ = self._check_inputs(SOI, FQ)
        return self._result(self._fixed_point(SOI, FQ))

    def reset(self, SOI: float = SOI0, FQ: float = FQ0) -> CycleResult:
        """Set the residual state to the noise-free steady state at (SOI, FQ),
        re-seed the RNG and return that steady cycle."""
        SOI, FQ = self._check_inputs(SOI, FQ)
        r = self._fixed_point(SOI, FQ)
        self.T_res = r["T_res"]
        self._rng = np.random.default_rng(self.variability.seed)
        self.cycle = 0
        return self._result(r)

    def step(self, SOI: float, FQ: float) -> CycleResult:
        """Run one engine cycle with the current residual state."""
        SOI, FQ = self._check_inputs(SOI, FQ)
        eps, z_c, z_i = self._draw()
        r = self._cycle(self.T_res, SOI, FQ, eps)
        self.T_res = r["T_res"]
        self.cycle += 1
        v = self.variability
        return self._result(r, r["CA50_true"] + v.noise_CA50 * z_c,
                            r["IMEP_true"] + v.noise_IMEP * z_i)

    def trace(self, SOI: float, FQ: float) -> dict:
        """Crank-angle trace of the cycle that step(SOI, FQ) would run now
        (same random draws), without changing any state."""
        SOI, FQ = self._check_inputs(SOI, FQ)
        st = self._rng.bit_generator.state
        eps, _, _ = self._draw()
        self._rng.bit_generator.state = st
        r = self._cycle(self.T_res, SOI, FQ, eps, want_trace=True)
        tr = r.pop("_trace")
        out = dict(theta=tr["theta"], V=tr["V"], p=tr["p"], T=tr["T"],
                   burned_fraction=tr["xb"], Q_cum=tr["Q_cum"],
                   Q_wall_cum=tr["Q_wall_cum"], gamma=tr["gamma"],
                   p_motored=tr["p_motored"], T_motored=tr["T_motored"])
        out["mass"] = np.array(tr["mass"])
        out["result"] = self._result(r)
        return out

    def get_state(self) -> dict:
        return {"T_res": float(self.T_res), "cycle": int(self.cycle),
                "rng": self._rng.bit_generator.state}

    def set_state(self, state: dict) -> None:
        T = state["T_res"]
        check_finite("T_res", T, "K", positive=True)
        self.T_res = float(T)
        self.cycle = int(state.get("cycle", 0))
        if "rng" in state:
            self._rng.bit_generator.state = state["rng"]
