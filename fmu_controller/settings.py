"""The controller's parameters and its per-cycle result: :class:`ControllerSettings` (absolute units,
validated) and :class:`ControllerOutput`; see :mod:`fmu_controller.controller` for the law they set."""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

__all__ = ["ControllerSettings", "ControllerOutput", "MAX_DELAY_CYCLES", "MAX_PREVIEW", "as_numbers"]

#: largest loop delay [cycles] ``delay_cycles`` accepts (a plausibility bound, not an algorithmic one)
MAX_DELAY_CYCLES = 10
#: preview targets beyond the command's target the FMUs take (inputs ``*_ref_preview[1..MAX_PREVIEW]``);
#: the PSSC uses up to N - 1 of them (the last one held beyond), the DSMC none (Eq. 7 needs H(k), H(k+1))
MAX_PREVIEW = 10


def as_numbers(name, v):
    """``v`` as a tuple of floats; a ValueError naming ``name`` if it is not a sequence of numbers."""
    try:
        a = tuple(float(x) for x in v)
    except (TypeError, ValueError):     # not iterable, or an entry float() does not read ("a", [1])
        raise ValueError(f"{name} must be a sequence of numbers, got {v!r}") from None
    return a


@dataclass
class ControllerSettings:
    """Controller parameters (absolute units).  ``lam`` is the paper's lambda (alias "lambda" in from_dict)."""

    law: str = "pssc"                     # "pssc" | "dsmc"
    N: int = 5
    beta_CA50: float = -0.5
    beta_IMEP: float = -0.5
    SOI_min: float = 20.0                 # CAD bTDC
    SOI_max: float = 60.0
    FQ_min: float = 15.0                  # mg/cycle
    FQ_max: float = 24.0
    CA50_min: float = -5.0                # CAD aTDC
    CA50_max: float = 25.0
    IMEP_min: float = 100.0               # kPa
    IMEP_max: float = 1200.0
    lam: float = 0.99
    objective: str = "qp"                 # "qp" | "socp"
    solver: str = "daqp"                  # "daqp" or any qpsolvers backend; "clarabel" for socp
    offset_free: bool = False
    delay_cycles: int = 1                 # loop delay assumed [cycles]: 1 Gauss-Seidel, 2 Jacobi masters
    xi_weight_CA50: float = 1.0
    xi_weight_IMEP: float = 0.1
    offset_weight_CA50: float = 1.0
    offset_weight_IMEP: float = 0.1
    track_weight_CA50: float = 0.0        # PSSC+ tracking-error weight [1/CAD], 0 = Eq. 20
    track_weight_IMEP: float = 0.0        # [1/kPa]
    move_weight_SOI: float = 0.0          # PSSC+ input-move weight [1/CAD], 0 = Eq. 20
    move_weight_FQ: float = 0.0           # [1/mg]
    preview: int = 0                      # preview targets used beyond the command's (0 = constant targets)
    steady_map: bool = False              # PSSC+: correct the model by its steady-state map (steady_map.py)
    reg: float = 1e-8
    kf_mode: str = "steady"               # "steady" | "time_varying"
    process_std_CA50: float = 0.5         # CAD per cycle, process noise entering through the output CA50
    process_std_IMEP: float = 5.0         # kPa per cycle, ... through IMEP
    meas_std_CA50: float = 1.0            # CAD, measurement noise
    meas_std_IMEP: float = 10.0           # kPa
    dist_std_CA50: float = 0.05           # CAD per cycle, random walk of the output disturbance (offset_free)
    dist_std_IMEP: float = 1.0            # kPa per cycle
    process_std: tuple | None = None      # per model state (state order), added to the output part;
                                          # None: model_process_std(model)
    meas_CA50_range: tuple = (-60.0, 90.0)
    meas_IMEP_range: tuple = (-500.0, 5000.0)
    ref_CA50_range: tuple = (-60.0, 90.0)
    ref_IMEP_range: tuple = (-500.0, 5000.0)
    solver_options: dict = field(default_factory=dict)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "ControllerSettings":
        d = dict(d)
        if "lambda" in d:
            d["lam"] = d.pop("lambda")
        names = {f.name for f in fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"unknown controller setting(s): {sorted(unknown)}")
        return cls(**d)

    def validate(self) -> None:
        """Raise ValueError naming the offending parameter and value."""
        if self.law not in ("pssc", "dsmc"):
            raise ValueError(f"law must be 'pssc' or 'dsmc', got {self.law!r}")
        if isinstance(self.N, bool) or not isinstance(self.N, (int, np.integer)) or self.N < 1:
            raise ValueError(f"N must be an integer >= 1, got N={self.N!r}")
        d = self.delay_cycles
        if isinstance(d, bool) or not isinstance(d, (int, np.integer)) or not 1 <= d <= MAX_DELAY_CYCLES:
            raise ValueError(f"delay_cycles must be an integer from 1 to {MAX_DELAY_CYCLES}, got delay_cycles={d!r}")
        pv = self.preview
        if isinstance(pv, bool) or not isinstance(pv, (int, np.integer)) or not 0 <= pv <= MAX_PREVIEW:
            raise ValueError(f"preview must be an integer from 0 to {MAX_PREVIEW}, got preview={pv!r}")
        scalars = ["beta_CA50", "beta_IMEP", "SOI_min", "SOI_max", "FQ_min", "FQ_max", "CA50_min",
                   "CA50_max", "IMEP_min", "IMEP_max", "lam", "xi_weight_CA50", "xi_weight_IMEP",
                   "offset_weight_CA50", "offset_weight_IMEP", "track_weight_CA50", "track_weight_IMEP",
                   "move_weight_SOI", "move_weight_FQ", "reg",
                   "process_std_CA50", "process_std_IMEP", "meas_std_CA50", "meas_std_IMEP", "dist_std_CA50",
                   "dist_std_IMEP"]
        for nm in scalars:
            v = getattr(self, nm)
            try:
                fv = float(v)
            except (TypeError, ValueError):
                raise ValueError(f"{nm} must be a number, got {nm}={v!r}") from None
            if not math.isfinite(fv):
                raise ValueError(f"{nm} must be finite, got {nm}={v!r}")
        for nm in ("beta_CA50", "beta_IMEP"):
            v = float(getattr(self, nm))
            if not abs(v) < 1.0:
                raise ValueError(f"{nm} must be inside the unit circle (|{nm}| < 1), got {nm}={v!r}")
        for lo, hi in (("SOI_min", "SOI_max"), ("FQ_min", "FQ_max"), ("CA50_min", "CA50_max"),
                       ("IMEP_min", "IMEP_max")):
            if not float(getattr(self, lo)) < float(getattr(self, hi)):
                raise ValueError(f"{lo} must be < {hi}, got {lo}={getattr(self, lo)!r}, {hi}={getattr(self, hi)!r}")
        if not 0.0 < float(self.lam) < 1.0:
            raise ValueError(f"lam (lambda) must be in (0, 1), got lam={self.lam!r}")
        for nm in ("xi_weight_CA50", "xi_weight_IMEP", "offset_weight_CA50", "offset_weight_IMEP",
                   "process_std_CA50", "process_std_IMEP", "meas_std_CA50", "meas_std_IMEP", "dist_std_CA50",
                   "dist_std_IMEP"):
            if not float(getattr(self, nm)) > 0:
                raise ValueError(f"{nm} must be > 0, got {nm}={getattr(self, nm)!r}")
        for nm in ("track_weight_CA50", "track_weight_IMEP", "move_weight_SOI", "move_weight_FQ"):
            if not float(getattr(self, nm)) >= 0:
                raise ValueError(f"{nm} must be >= 0, got {nm}={getattr(self, nm)!r}")
        if float(self.reg) < 0:
            raise ValueError(f"reg must be >= 0, got reg={self.reg!r}")
        if not isinstance(self.steady_map, (bool, np.bool_)):
            raise ValueError(f"steady_map must be true or false, got steady_map={self.steady_map!r}")
        if self.objective not in ("qp", "socp"):
            raise ValueError(f"objective must be 'qp' or 'socp', got objective={self.objective!r}")
        if not isinstance(self.solver, str) or not self.solver:
            raise ValueError(f"solver must be a solver name, got solver={self.solver!r}")
        if self.kf_mode not in ("steady", "time_varying"):
            raise ValueError(f"kf_mode must be 'steady' or 'time_varying', got kf_mode={self.kf_mode!r}")
        if self.process_std is not None and not all(math.isfinite(x) and x >= 0
                                                    for x in as_numbers("process_std", self.process_std)):
            raise ValueError(f"process_std must be finite and >= 0, got process_std={self.process_std!r}")
        for nm in ("meas_CA50_range", "meas_IMEP_range", "ref_CA50_range", "ref_IMEP_range"):
            v = as_numbers(nm, getattr(self, nm))
            if len(v) != 2 or not v[0] < v[1] or any(math.isnan(x) for x in v):
                raise ValueError(f"{nm} must be (low, high) with low < high, got {nm}={getattr(self, nm)!r}")


@dataclass(slots=True)
class ControllerOutput:
    """One step's result (absolute units)."""

    SOI: float            # CAD bTDC, command for the next cycle
    FQ: float             # mg/cycle
    CA50_adm: float       # admissible reference y~_d (PSSC; as far as the map reaches) / target (DSMC), CAD aTDC
    IMEP_adm: float       # kPa
    T_soc_est: float      # K (NaN: the model has no T_soc state)
    P_soc_est: float      # kPa (NaN: the model has no P_soc state)
    status: int           # Status bits (``Status(status)`` names them), 0 normally
    solve_time: float     # s, law computation (QP/SOCP incl. vector update; DSMC evaluation)
    message: str = ""
    step_time: float = 0.0  # s, whole step() call
