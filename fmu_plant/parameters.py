"""The RCCI engine model's inputs and configuration: nominal inputs and their validity ranges, fuel and gas
constants, the operating conditions, the sub-model parameters (values and sources: ``fmu_plant/MODEL.md``)
and the per-cycle result record of :class:`~fmu_plant.engine.RCCIEngineModel`."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

__all__ = [
    "SOI0", "FQ0", "SOI_LIMITS", "FQ_LIMITS", "CA50_MISFIRE",
    "OperatingConditions", "EngineParameters", "CycleResult", "cycle_period", "check_finite",
]

# ---------------------------------------------------------------------------
# Public constants
# ---------------------------------------------------------------------------
SOI0: float = 40.0          # [CAD bTDC] nominal start of injection (mid-box)
FQ0: float = 19.0           # [mg/cycle] nominal total fuel quantity
SOI_LIMITS = (0.0, 90.0)    # [CAD bTDC] validity range of SOI
FQ_LIMITS = (0.0, 60.0)     # [mg/cycle]; 60 mg ~ phi 2 at PR 20 (physical cap)
CA50_MISFIRE = 30.0         # [CAD aTDC] CA50 reported for a cycle without SOC

R_GAS = 287.0               # [J/(kg K)] gas constant of the (lean) charge
AFR_ST_ISO = 15.05          # stoichiometric AFR iso-octane [lit]
AFR_ST_HEP = 15.13          # stoichiometric AFR n-heptane [lit]
LHV_ISO = 44.3e6            # [J/kg]
LHV_HEP = 44.6e6            # [J/kg]


def cycle_period(N_e: float) -> float:
    """Duration of one engine cycle (720 CAD) [s] at engine speed N_e [rpm]."""
    return 120.0 / N_e

def check_finite(name: str, value: Any, unit: str, *, positive: bool = False,
                 nonneg: bool = False, lo: float | None = None,
                 hi: float | None = None) -> None:
    """ValueError naming ``name`` (with its value and ``unit``) unless ``value`` is a finite number, > 0 with
    ``positive``, >= 0 with ``nonneg`` and within [``lo``, ``hi``] if both are given."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {value!r}: must be a finite number") from None
    u = f" {unit}" if unit else ""
    if not math.isfinite(v):
        raise ValueError(f"{name} = {value!r}{u}: must be a finite number")
    if positive and v <= 0.0:
        raise ValueError(f"{name} = {value!r}{u}: must be a finite number > 0")
    if nonneg and v < 0.0:
        raise ValueError(f"{name} = {value!r}{u}: must be a finite number >= 0")
    if lo is not None and hi is not None and not (lo <= v <= hi):
        raise ValueError(f"{name} = {value!r}{u}: must be within [{lo}, {hi}]{u}")

# ---------------------------------------------------------------------------
# Configuration dataclasses
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class OperatingConditions:
    """Slowly varying engine operating conditions."""
    PR: float = 20.0        # [%] premixed ratio (port iso-octane mass fraction)
    T_in: float = 333.1     # [K] intake manifold temperature
    P_in: float = 95.0      # [kPa] intake manifold pressure
    N_e: float = 1000.0     # [rpm] engine speed

    def validate(self) -> None:
        check_finite("PR", self.PR, "%", lo=0.0, hi=100.0)
        check_finite("T_in", self.T_in, "K", positive=True)
        check_finite("T_in", self.T_in, "K", lo=200.0, hi=600.0)
        check_finite("P_in", self.P_in, "kPa", positive=True)
        check_finite("P_in", self.P_in, "kPa", lo=20.0, hi=400.0)
        check_finite("N_e", self.N_e, "rpm", positive=True)
        check_finite("N_e", self.N_e, "rpm", lo=300.0, hi=6000.0)

@dataclass(frozen=True)
class EngineParameters:
    """Geometry and sub-model parameters (see MODEL.md for sources)."""
    # geometry (GM 2.0 L Ecotec LHU-type) [lit] / valve timing [est]
    bore: float = 0.086          # [m]
    stroke: float = 0.086        # [m]
    rod: float = 0.1455          # [m]
    CR: float = 9.2              # [-] geometric compression ratio
    theta_ivc: float = -132.0    # [CAD aTDC]
    theta_evo: float = 132.0     # [CAD aTDC]
    dtheta: float = 1.0          # [CAD] grid step
    # gas exchange / residual [est]
    X_r: float = 0.04            # [-] residual mass fraction
    P_exh: float = 101.3         # [kPa] exhaust back pressure
    kappa_exh: float = 0.75      # [-] residual cooling in exhaust stroke:
    #                              T_res = T_wall + kappa (T_blowdown - T_wall)
    # gas properties: gamma(T) = g0 - g1 (T - 300)  [lit fit]
    gamma0: float = 1.38
    gamma1: float = 7.0e-5       # [1/K]
    # heat transfer: Woschni (1967) with Chang et al. (2004) C2/6 [lit]
    T_wall: float = 420.0        # [K]
    C_wht: float = 1.3           # [-] Woschni multiplier (calibration)
    # ignition: tau = A P[atm]^-n exp(E/T), A = A0 * f(PR, phi, SOI)
    A0: float = 3.4e-8           # [s] at PR_ref, phi_ref, SOI_ref
    n_p: float = 1.0
    E_ign: float = 10000.0       # [K]
    PR_ref: float = 20.0         # [%]
    phi_ref: float = 0.65
    SOI_ref: float = 40.0        # [CAD bTDC]
    k_PR: float = 0.02           # [1/%]  d ln A / d PR (more iso-octane, slower)
    k_phi: float = 0.2           # [-]    A ~ (phi/phi_ref)^-k_phi
    k_SOI: float = 1.3           # [-] ln A += k_SOI (1 - (SOI_ref+SOI_off)/(SOI+SOI_off))
    SOI_off: float = 5.0         # [CAD]  (more premixing time -> less reactive)
    theta_soc_late: float = 20.0  # [CAD aTDC] misfire if no SOC before this
    # Wiebe combustion
    wiebe_a: float = 6.908
    wiebe_m: float = 2.0
    dur_ref: float = 18.0        # [CAD] total burn duration at T_ref, phi_ref
    T_dur_ref: float = 740.0     # [K]
    E_dur: float = 6000.0        # [K]   duration ~ exp(E_dur (1/T_soc - 1/T_ref))
    k_dur_phi: float = 0.3       # [-]   duration ~ (phi/phi_ref)^-k_dur_phi
    eta_max: float = 0.86        # [-]   max chemical combustion efficiency
    phi_eta: float = 0.15        # [-]   eta_c = eta_max phi^2/(phi^2+phi_eta^2)
    theta_quench: float = 35.0   # [CAD aTDC] CA50 at which half the charge quenches
    w_quench: float = 3.0        # [CAD] width of the quench transition
    misfire_bf: float = 0.5      # [-]   misfire if eta_c * bf < misfire_bf * eta_max
    # variability split: share of CA50 variance caused by T_ivc fluctuations
    cv_share_Tivc: float = 0.5


@dataclass(frozen=True)
class CycleResult:
    CA50: float              # [CAD aTDC] reported (with measurement noise)
    IMEP: float              # [kPa] reported (with measurement noise)
    CA50_true: float         # [CAD aTDC]
    IMEP_true: float         # [kPa] gross closed-cycle IMEP (IVC->EVO)
    T_soc: float             # [K]
    P_soc: float             # [kPa]
    SOC: float               # [CAD aTDC]
    misfire: bool
    burned_fraction: float   # [-] Wiebe burned fraction at EVO
    combustion_efficiency: float  # [-] fraction of fuel LHV released
    Q_released: float        # [J]
    T_res: float             # [K] residual temperature passed to next cycle
    T_ivc: float             # [K]
    P_ivc: float             # [kPa]
    phi: float               # [-] global equivalence ratio
    p_max: float             # [kPa]
    T_max: float             # [K]
    Q_wall: float            # [J] wall heat loss IVC->EVO
    burn_duration: float     # [CAD] Wiebe total duration
    ignited: bool            # SOC reached before theta_soc_late
    SOI: float               # [CAD bTDC] input used
    FQ: float                # [mg/cycle] input used
