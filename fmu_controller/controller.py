"""Per-cycle RCCI controller: Kalman filter + PSSC (or DSMC), used by the FMU adapters.

Timing convention
-----------------
``step(CA50, IMEP, CA50_ref, IMEP_ref)`` is called once per engine cycle with
the measurement of the cycle just completed, i.e. ``y(k) = C x(k)``, and
returns ``u(k)`` = (SOI, FQ) to apply to the NEXT cycle; in the model
``x(k+1) = A x(k) + B u(k)``.  Inside one call::

    x(k|k)   = x(k|k-1) + M (y(k) - C x(k|k-1))   filter correction (skipped if y(k) is rejected)
    u(k)     = law(x(k|k), y_d(k))                PSSC (Eq. 20) or DSMC (Eq. 7), clipped to the box
    x(k+1|k) = A x(k|k) + B u(k)                  filter prediction with the command actually returned

The first call uses the prior x(0|-1) = operating point.

Preview, steady-state map and the published admissible reference
-----------------------------------------------------------------
The targets the law tracks, y_d(k) .. y_d(k+Nl) (``preview``, ``steady_map``, ``CA50_adm``/``IMEP_adm``):
:mod:`fmu_controller.targets` ("Preview", "Steady-state map", "Published admissible reference").

Filter noise (``process_std_*``, ``meas_std_*``, ``dist_std_*``) from the plant's
----------------------------------------------------------------------------------
``Q = diag(process_std^2) + C' diag(process_std_CA50^2, process_std_IMEP^2) C``
(process noise per state plus noise entering through each output),
``R = diag(meas_std_CA50^2, meas_std_IMEP^2)``, ``Qd = diag(dist_std_*^2)``.
Choosing them from the engine FMU's parameters: its cyclic variability
(``cv_*``, std. dev. of the output from cycle to cycle at constant inputs)
is, to this model, mostly white (the residual gas carries little of it to the
next cycle), so it belongs in R with the sensor noise:
``meas_std = sqrt(cv^2 + noise^2)``.  ``process_std_*`` and ``dist_std_*``
then state how fast the estimate may follow a real change: small values give
commands that do not chase the noise (the ideal open loop holds the steady
input), large ones a fast response to model error (with ``offset_free``) on a
quiet plant.  The defaults are 0.5 CAD, 5 kPa (process); 1 CAD, 10 kPa (measurement);
0.05 CAD, 1 kPa (disturbance).

Loop delay (``delay_cycles`` = d, default 1)
--------------------------------------------
The command returned with y(k) applied d - 1 cycles later than the next cycle (d = 2 under Jacobi
masters): :mod:`fmu_controller.delay` ("Loop delay").

Status codes (``Status``, a bit set; ``status == 0`` is the normal case)
------------------------------------------------------------------------
====  ==================  ===========================================================================
bit   name                meaning
====  ==================  ===========================================================================
0     OK                  law computed normally (PSSC solved to optimality, or DSMC unsaturated)
1     MEAS_REJECTED       CA50/IMEP NaN, inf or outside ``meas_*_range``: filter correction skipped,
                          the model prediction is used as the state estimate
2     REF_REJECTED        CA50_ref/IMEP_ref NaN, inf or outside ``ref_*_range``: last valid reference
                          held (the operating-point output before any valid one)
4     FALLBACK_SHIFTED    PSSC infeasible / solver failure: next move of the previous optimal plan used
8     FALLBACK_DSMC       PSSC failed and no previous plan left: saturated DSMC towards the last
                          admissible reference (the target if there is none)
16    SATURATED           the DSMC command (law="dsmc" or fallback) was clipped to the input box
32    ESTIMATE_RESET      the state estimate became non-finite: filter reset to the operating point,
                          previous command held
64    INTERNAL_ERROR      unexpected exception inside step(): previous command held (see message)
====  ==================  ===========================================================================

Outputs are always finite and inside [SOI_min, SOI_max] x [FQ_min, FQ_max].

Default settings (``ControllerSettings``) and why
-------------------------------------------------
* ``N = 5`` cycles (the paper's horizon); ``lam = 0.99`` (terminal-set contraction).
* ``beta_CA50 = beta_IMEP = -0.5``: under the sliding law ``s(k+1) = -beta s(k)``, so the
  tracking error halves every cycle, monotonically (positive beta would alternate sign,
  beta = 0 is dead-beat and amplifies cyclic variability).
* input box SOI 20-60 CAD bTDC, FQ 15-24 mg/cycle (FQ_min = 15 as in the paper's Fig. 3).
* output bounds CA50 -5..25 CAD aTDC, IMEP 100..1200 kPa: safety limits wide enough not to
  bind in normal operation (the input box limits the reachable loads first).
* ``objective = "qp"`` with ``solver = "daqp"``: see pssc.py (fast, exact active-set solution;
  same steady states as the exact-norm SOCP).
* weights: ``xi_weight = (1, 0.1)`` and ``offset_weight = (1, 0.1)`` per (CA50 [CAD], IMEP [kPa]):
  1 CAD is worth 10 kPa (the paper's identity weights are dominated by the kPa-sized IMEP).
* Kalman: ``process_std_CA50 = 0.5 CAD``, ``process_std_IMEP = 5 kPa`` per cycle through the outputs,
  ``process_std = (0, 5 K, 20 kPa, 0)`` on the states (CA50, T_soc, P_soc, IMEP), ``meas_std_CA50 = 1 CAD``,
  ``meas_std_IMEP = 10 kPa``; ``dist_std_CA50 = 0.05 CAD``, ``dist_std_IMEP = 1 kPa`` per-cycle random walk of
  the output disturbance (offset_free only); see "Filter noise" above.
  ``process_std = None`` (the default) takes the model's own ``process_std`` (JSON key) if it carries
  one, else these values for the physical four states; a model whose states are not these four (a
  black-box model, ``cosim.tools.identification.identify_arx``) must carry its own or be given one
  (:func:`model_process_std`).
* ``T_soc_est``/``P_soc_est`` come from the states named ``T_soc``/``P_soc``; a model without them
  (black-box, no physical states) gives NaN there: no estimate, rather than a number that means nothing.
* ``preview = 0``, ``track_weight_CA50 = track_weight_IMEP = 0``, ``move_weight_SOI = move_weight_FQ = 0``
  (Eq. 20; the PSSC+ preset of psscplus_fmu.py sets them; the move cost gets u(k-1) = the last command
  returned, pssc.py "Tracking and move cost").
* ``offset_free = False`` (as in the paper); True adds the output-disturbance estimate.
* ``delay_cycles = 1``: loop delay assumed by the controller, in cycles from a measurement to the
  application of the command computed from it (1: Gauss-Seidel master; 2: Jacobi masters); an integer
  from 1 to ``MAX_DELAY_CYCLES`` (see "Loop delay").
* plausibility windows: measurements and references with CA50 outside -60..90 CAD aTDC or IMEP outside
  -500..5000 kPa are rejected.
* all bounds must be finite (NaN/inf bounds raise ValueError); ``lam`` is the paper's lambda
  (``ControllerSettings.from_dict`` also accepts the key "lambda").

Offset-free mode: the filter estimates an output disturbance d (kalman.py) and the law tracks
``y_d - d`` with the model; the input box stays exact, the output bounds and the terminal set
apply to the model output ``C x`` (not shifted by d).  ``CA50_adm``/``IMEP_adm`` are reported in
measured-output terms (``y~ + d``).

Structure of ``step()``: one flow, each stage written once.
(1) ``_read_targets`` (targets.py): plausibility of measurement and targets, the steady-state map's corrections, the
target trajectory; (2) ``_estimate``: estimate + law vectors into one buffer ``[x(k|k); target; law
vectors]`` (PSSC: the QP's f, bupper, blower; DSMC: u_eq of Eq. 7): with ``kf_mode="steady"`` and a
valid measurement this is ONE fused mat-vec (``_build_buffers``; the filter prior lives in its input
vector), otherwise ``kf.correct``/``skip_correct`` followed by the law's own ``load_vectors`` -- both routes
fill the same buffer, which the law reads in place (``bind_vectors``); same results (tested: daqp, DSMC);
(3) ``_solve``: the law's solve from those vectors (``PSSC.solve_vectors``: persistent ``daqp.Model``
update/solve, a qpsolvers backend or Clarabel; DSMC: the vector is the command) and the fallbacks
(fallback.py);
(4) ``_apply``: clipping with Python floats, SATURATED, ``kf.predict`` with the command applied (the
delay queue's ``_filter_predict``, delay.py), plan bookkeeping, output.  Its cost per cycle against a bare ``daqp.solve`` of the same QP:
``benchmarks/controller.py``.
"""
from __future__ import annotations

import math
import time
from dataclasses import replace

import numpy as np

from .delay import LoopDelay
from .dsmc import DSMC
from .fallback import PlanFallback
from .kalman import PHYSICAL_PROCESS_STD, PHYSICAL_STATES  # noqa: F401  (re-exported)
from .kalman import KalmanFilter, model_process_std, process_covariance
from .linear_model import LinearModel
from .pssc import PSSC
from .settings import MAX_DELAY_CYCLES, MAX_PREVIEW, ControllerOutput, ControllerSettings, as_numbers
from .sliding import SlidingDesign, validate_beta
from .status import BIT as _BIT
from .status import Status
from .steady_map import SteadyStateMap
from .targets import TargetStage
from .terminal_set import box_rows, tracking_invariant_set

__all__ = ["Status", "ControllerSettings", "ControllerOutput", "CycleController", "operating_point_output",
           "MAX_DELAY_CYCLES", "MAX_PREVIEW"]
# also importable from here: the filter's noise defaults (kalman.py) model_process_std, process_covariance,
# PHYSICAL_STATES, PHYSICAL_PROCESS_STD


def _index(names, name, default):
    """Position of the variable ``name`` in ``names``, else ``default`` (positional models)."""
    return names.index(name) if name in names else default


class CycleController(TargetStage, PlanFallback, LoopDelay):
    """Kalman filter + PSSC/DSMC, one ``step()`` per engine cycle (see module docstring; the target stage,
    the fallbacks and the loop delay are the mixins of targets.py, fallback.py and delay.py)."""

    def __init__(self, model: LinearModel, settings: ControllerSettings | None = None,
                 law: str | None = None, *, fused: bool = True) -> None:
        """``law`` ("pssc" | "dsmc"), if given, overrides ``settings.law``.  ``fused=False`` computes
        step()'s stage 2 always by the filter's correction and the law's own vectors, never by the one
        fused product (the same outputs; see :attr:`fused` and "Structure of step()")."""
        s = settings if settings is not None else ControllerSettings()
        if isinstance(s, dict):
            s = ControllerSettings.from_dict(s)
        if law is not None:
            s = replace(s, law=law)
        s.validate()
        self.settings = s
        self.model = model
        if model.p != model.m:
            raise ValueError(f"the controller needs as many outputs as inputs, model has {model.p} outputs, "
                             f"{model.m} inputs")
        self._locate_variables(model)
        self._build_law(model, s)
        self._build_filter(model, s)
        self._build_horizon(model, s)
        self._build_step_constants(model, s, fused)
        self._build_buffers()
        self.reset()

    def _locate_variables(self, model: LinearModel) -> None:
        """Positions of CA50/IMEP in the outputs, SOI/FQ in the inputs (else positional: 0, 1) and
        T_soc/P_soc in the states (physical estimates only from states named so: a black-box model
        has none, NaN outputs)."""
        self._iy_ca50 = _index(model.outputs, "CA50", 0)
        self._iy_imep = _index(model.outputs, "IMEP", 1)
        self._iu_soi = _index(model.inputs, "SOI", 0)
        self._iu_fq = _index(model.inputs, "FQ", 1)
        self._ix_t = _index(model.states, "T_soc", None)
        self._ix_p = _index(model.states, "P_soc", None)
        if len({self._iy_ca50, self._iy_imep}) != 2 or len({self._iu_soi, self._iu_fq}) != 2:
            raise ValueError("model outputs must contain CA50 and IMEP, inputs SOI and FQ (or be positional)")
        self._n, self._m = model.n, model.m

    def _output_vector(self, ca50, imep) -> np.ndarray:
        """A vector in the model's output order from its CA50 and IMEP entries."""
        v = np.zeros(self.model.p)
        v[self._iy_ca50], v[self._iy_imep] = ca50, imep
        return v

    def _input_vector(self, soi, fq) -> np.ndarray:
        """A vector in the model's input order from its SOI and FQ entries."""
        v = np.zeros(self.model.m)
        v[self._iu_soi], v[self._iu_fq] = soi, fq
        return v

    def _build_law(self, model: LinearModel, s: ControllerSettings) -> None:
        """Input and output boxes, the sliding design (Eq. 5-7), the DSMC and, for law "pssc", the
        terminal set (Eq. 17) and the PSSC (Eq. 20)."""
        out, inp = self._output_vector, self._input_vector
        self.u_min = inp(s.SOI_min, s.FQ_min)
        self.u_max = inp(s.SOI_max, s.FQ_max)
        self.y_min = out(s.CA50_min, s.IMEP_min)
        self.y_max = out(s.CA50_max, s.IMEP_max)
        beta = np.diag(out(s.beta_CA50, s.beta_IMEP))
        validate_beta(beta, model.m)
        self.design = SlidingDesign(model.A, model.B, model.C, beta)
        self.dsmc = DSMC(model, beta, self.u_min, self.u_max, design=self.design)
        x0, u0, y0 = model.x0, model.u0, model.y0
        self._x0, self._u0, self._y0 = x0, u0, y0
        self._u_lo = self.u_min - u0
        self._u_hi = self.u_max - u0
        self.T = None
        self.pssc = None
        if s.law == "pssc":
            Fx, fx = box_rows(self.y_min - y0, self.y_max - y0, model.C)
            Fu, fu = box_rows(self._u_lo, self._u_hi)
            self.T = tracking_invariant_set(self.design, Fx, fx, Fu, fu, lam=s.lam)
            self.pssc = PSSC(self.design, self.T, int(s.N), self._u_lo, self._u_hi, self.y_min - y0,
                             self.y_max - y0, objective=s.objective, solver=s.solver,
                             xi_weight=out(s.xi_weight_CA50, s.xi_weight_IMEP),
                             offset_weight=out(s.offset_weight_CA50, s.offset_weight_IMEP),
                             reg=s.reg, solver_options=s.solver_options,
                             track_weight=out(s.track_weight_CA50, s.track_weight_IMEP),
                             move_weight=inp(s.move_weight_SOI, s.move_weight_FQ))

    def _build_filter(self, model: LinearModel, s: ControllerSettings) -> None:
        """The Kalman filter with the noise of "Filter noise" (module docstring)."""
        out, n = self._output_vector, model.n
        pstd = np.asarray(model_process_std(model) if s.process_std is None else as_numbers("process_std", s.process_std))
        if pstd.size != n:
            raise ValueError(f"process_std needs {n} values (one per state {model.states}), got {s.process_std!r}")
        self.kf = KalmanFilter(model.A, model.B, model.C,
                               Q=process_covariance(model.C, pstd, out(s.process_std_CA50, s.process_std_IMEP)),
                               R=out(s.meas_std_CA50, s.meas_std_IMEP) ** 2, offset_free=s.offset_free,
                               Qd=out(s.dist_std_CA50, s.dist_std_IMEP) ** 2, mode=s.kf_mode)
        self._na = self.kf.na
        self._y = np.zeros(model.p)

    def _build_horizon(self, model: LinearModel, s: ControllerSettings) -> None:
        """The law's horizon Nl (targets y_d(k) .. y_d(k+Nl) enter: PSSC N, DSMC 1), the previewed cycles
        used, the steady-state map and the plant's reachable outputs on it (see "Preview", "Steady-state map",
        "Published admissible reference")."""
        self._Nl = int(s.N) if self.pssc is not None else 1
        self._npv = int(s.preview)
        self._pv_used = min(self._npv, self._Nl - 1)
        self._ssm = SteadyStateMap.from_model(model) if s.steady_map else None
        self._map_known = None                                 # (input, error) the map evaluated last step
        self._reach = self._reachable_outputs(model)          # "Published admissible reference"
        self._reach_last = (math.nan,) * 4                     # (CA50, IMEP) -> published, of the last new point

    def _build_step_constants(self, model: LinearModel, s: ControllerSettings, fused: bool) -> None:
        """What step() reads as Python floats (plausibility windows, operating point), the loop delay
        and the route of stage 2 (the fused product needs the steady filter and d = 1)."""
        self._meas_lims = (float(s.meas_CA50_range[0]), float(s.meas_CA50_range[1]),
                           float(s.meas_IMEP_range[0]), float(s.meas_IMEP_range[1]))
        self._ref_lims = (float(s.ref_CA50_range[0]), float(s.ref_CA50_range[1]),
                          float(s.ref_IMEP_range[0]), float(s.ref_IMEP_range[1]))
        x0, u0, y0 = self._x0, self._u0, self._y0
        self._u0f = (float(u0[self._iu_soi]), float(u0[self._iu_fq]))
        self._y0f = (float(y0[self._iy_ca50]), float(y0[self._iy_imep]))
        self._y0l = y0.tolist()
        self._u0l = u0.tolist()
        self._x0t = float(x0[self._ix_t]) if self._ix_t is not None else math.nan
        self._x0p = float(x0[self._ix_p]) if self._ix_p is not None else math.nan
        self._delay = int(s.delay_cycles)
        self._Ad = np.ascontiguousarray(model.A, dtype=float)   # prediction through pending commands
        self._Bd = np.ascontiguousarray(model.B, dtype=float)
        self._fast = bool(fused) and s.kf_mode == "steady" and self._delay == 1

    def _build_buffers(self) -> None:
        """Per-cycle data of step() stage 2, filled by either route:

        buf = [x(k|k) (na); target y_d - y0 - d(k|k) (p); law vectors (PSSC: f, bupper, blower; DSMC: u_eq)]

        The law vectors are the law's own storage (``bind_vectors``), so its solve reads them in place.
        Fused route (steady filter): buf = Mstack q, ONE product, q = [x(k|k-1) (na); y(k) (p); y_d (p); 1]
        (absolute y), with the filter prior living inside q.  Separate route: kf.correct/skip_correct,
        then the law's ``load_vectors``.
        """
        kf = self.kf
        law = self.pssc if self.pssc is not None else self.dsmc
        na, n, p = self._na, self._n, self.model.p
        nq = na + 2 * p + 1
        y0 = self._y0
        M = kf.M_steady
        Mpost = np.zeros((na, nq))
        Mpost[:, :na] = np.eye(na) - M @ kf.C
        Mpost[:, na:na + p] = M
        Mpost[:, -1] = -M @ y0
        # law parameter [x(k|k)[:n]; target], target = y_d - y0 - d(k|k)
        Mp = np.zeros((n + p, nq))
        Mp[:n] = Mpost[:n]
        Mp[n:, na + p:na + 2 * p] = np.eye(p)
        Mp[n:, -1] = -y0
        if kf.offset_free:
            Mp[n:] -= Mpost[n:]
        Mv = law.vector_map @ Mp
        Mv[:, -1] += law.vector_offset
        self._Mstack = np.asfortranarray(np.vstack([Mpost, Mp[n:], Mv]))   # F order: fastest mat-vec here
        self._buf = np.zeros(self._Mstack.shape[0])
        self._b_post = self._buf[:na]
        self._b_tgt = self._buf[na:na + p]
        law.bind_vectors(self._buf[na + p:])
        self._q = np.zeros(nq)
        self._q[-1] = 1.0
        self._q[:na] = kf.x_prior
        kf.x_prior = self._q[:na]      # kf.predict/reset update it in place
        self._qy = (na + self._iy_ca50, na + self._iy_imep)
        self._qr = (na + p + self._iy_ca50, na + p + self._iy_imep)
        self._nU = self.pssc.nU if self.pssc is not None else 0
        self._u_lo_l = self._u_lo.tolist()
        self._u_hi_l = self._u_hi.tolist()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Back to the operating point: estimate x0, command u0 (clipped), no plan."""
        self.kf.reset()
        self._u_last = np.clip(self._u0, self.u_min, self.u_max) - self._u0   # deviation
        self._u_before = self._u_last             # the command before the last one (steady_map's lag)
        self._ref_last = self._y0.copy()
        self._plan = None
        self._plan_z = None
        self._plan_pos = 0
        self._y_adm_dev = None
        self.cycle = 0
        self._reset_delay()

    def get_state(self) -> dict:
        """Everything step() carries from cycle to cycle, as plain JSON data: filter prior,
        posterior and covariance, last command, last valid reference, previous plan and
        admissible reference, pending delayed commands, cycle count and the law's solver warm
        start (see :meth:`PSSC.get_state` for DAQP's: saving resets it to a cold start).
        :meth:`set_state` on a controller built with the same model and settings restores it
        exactly: the following steps give bit-identical outputs."""
        plan = self._current_plan()
        return {
            "law": self.settings.law,
            "delay_cycles": self._delay,
            "sizes": [self._n, self._m, self._na],
            "kf": self.kf.get_state(),
            "u_last": self._u_last.tolist(),
            "u_before": self._u_before.tolist(),
            "ref_last": self._ref_last.tolist(),
            "plan": None if plan is None else plan.tolist(),
            "plan_pos": int(self._plan_pos),
            "y_adm_dev": None if self._y_adm_dev is None else np.asarray(self._y_adm_dev, float).tolist(),
            "pending": None if self._pending is None else [u.tolist() for u in self._pending],
            "u_applied": None if self._u_applied is None else self._u_applied.tolist(),
            "x_prev": None if self._x_prev is None else self._x_prev.tolist(),
            "cycle": int(self.cycle),
            "pssc": None if self.pssc is None else self.pssc.get_state(),
        }

    def set_state(self, state: dict) -> None:
        """Restore :meth:`get_state`'s result; ValueError (nothing changed) if it does not fit or holds a
        non-finite command, reference, plan or delay entry (the filter's own state may have diverged:
        step() then resets it, ESTIMATE_RESET)."""
        n, m, na = self._n, self._m, self._na
        if state["law"] != self.settings.law or int(state["delay_cycles"]) != self._delay:
            raise ValueError(f"controller state of law {state['law']!r}, delay_cycles {state['delay_cycles']!r}; "
                             f"this controller: {self.settings.law!r}, {self._delay}")
        if list(state["sizes"]) != [n, m, na]:
            raise ValueError(f"controller state sizes {state['sizes']!r}, expected {[n, m, na]}")

        def finite(name, a):    # the outputs stay finite only if what the law starts from is
            if not np.all(np.isfinite(a)):
                raise ValueError(f"controller state {name}: not finite, {a.tolist()}")
            return a

        def vec(name, v, size):
            a = np.array(v, dtype=float)
            if a.shape != (size,):
                raise ValueError(f"controller state {name}: shape {a.shape}, expected ({size},)")
            return finite(name, a)

        u_last = vec("u_last", state["u_last"], m)
        u_before = vec("u_before", state.get("u_before", state["u_last"]), m)
        ref_last = vec("ref_last", state["ref_last"], self.model.p)
        plan = None if state["plan"] is None else np.array(state["plan"], dtype=float)
        if plan is not None and (plan.ndim != 2 or plan.shape[1] != m):
            raise ValueError(f"controller state plan: shape {plan.shape}, expected (N, {m})")
        if plan is not None:
            finite("plan", plan)
        y_adm = None if state["y_adm_dev"] is None else vec("y_adm_dev", state["y_adm_dev"], self.model.p)
        pending = state["pending"]
        if (pending is None) != (self._pending is None) or (pending is not None and len(pending) != self._delay - 1):
            raise ValueError(f"controller state: {pending!r} pending commands for delay_cycles {self._delay}")
        pending = None if pending is None else [vec("pending", u, m) for u in pending]
        u_applied = None if pending is None else vec("u_applied", state["u_applied"], m)
        x_prev = None if pending is None else vec("x_prev", state["x_prev"], n)
        if (state["pssc"] is None) != (self.pssc is None):
            raise ValueError("controller state: solver warm start does not match the law")
        self.kf.check_state(state["kf"])                 # validate everything before changing anything
        if self.pssc is not None:
            self.pssc.check_state(state["pssc"])
        self.kf.set_state(state["kf"])
        if self.pssc is not None:
            self.pssc.set_state(state["pssc"])
        self._u_last, self._ref_last, self._u_before = u_last, ref_last, u_before
        self._plan, self._plan_z, self._plan_pos = plan, None, int(state["plan_pos"])
        self._y_adm_dev = y_adm
        self._pending, self._u_applied, self._x_prev = pending, u_applied, x_prev
        self.cycle = int(state["cycle"])

    def initial_output(self) -> ControllerOutput:
        """What to publish before the first step(): the operating-point command (clipped to the box),
        the last valid reference (operating-point output initially) and the current estimate."""
        ya = self._ref_last - self._y0
        return self._output(self._u_last, ya, _BIT.OK, "initial output, no step yet; ", 0.0, time.perf_counter())

    @property
    def fused(self) -> bool:
        """Whether step()'s stage 2 is the one fused product (steady filter, delay_cycles 1, a valid
        measurement, not built with ``fused=False``; see "Structure of step()")."""
        return self._fast

    @property
    def plan(self):
        """Last optimal input plan (absolute, N x m) or None."""
        p = self._current_plan()
        return None if p is None else p + self._u0

    # ------------------------------------------------------------------ step
    def step(self, CA50: float, IMEP: float, CA50_ref: float, IMEP_ref: float,
             CA50_preview=(), IMEP_preview=()) -> ControllerOutput:
        """Measurement y(k) of the cycle just completed -> command u(k) for the next cycle.

        ``CA50_ref``/``IMEP_ref`` are the targets of the cycle the command is for, y_d(k+1);
        ``*_preview[j-1]`` those of cycle k+1+j (used for j <= ``preview``, see "Preview").
        The stages set the step's ``Status`` bits and message in ``_status``/``_msg``."""
        t0 = time.perf_counter()
        self._status = _BIT.OK
        self._msg = ""
        solve_time = 0.0
        try:
            meas_ok, CA50, IMEP, anchor, delta, E = self._read_targets(CA50, IMEP, CA50_ref, IMEP_ref,
                                                                       CA50_preview, IMEP_preview)
            x_law, t1 = self._estimate(meas_ok, CA50, IMEP, anchor, delta)
            if not math.isfinite(self._b_post.dot(self._b_post)):
                return self._hold_after_reset(t0)
            u_dev, y_adm, from_dsmc = self._solve(x_law)
            solve_time = time.perf_counter() - t1
            return self._apply(u_dev, y_adm, from_dsmc, delta, E, solve_time, t0)
        except Exception as exc:  # never crash: hold the last command
            return self._hold_after_error(exc, solve_time, t0)

    def _estimate(self, meas_ok, CA50, IMEP, anchor, delta):
        """Stage 2: estimate and law vectors into buf = [x(k|k); target; law vectors], by the fused product
        or by the filter's correction and the law's ``load_vectors``.  Returns (state the law acts on, the time
        the law's part began)."""
        kf, n, pssc = self.kf, self._n, self.pssc
        post = self._b_post
        if self._fast and meas_ok:    # one fused product; q[:na] is kf.x_prior (a view)
            q = self._q
            q[self._qy[0]] = CA50
            q[self._qy[1]] = IMEP
            q[self._qr[0]] = anchor[self._iy_ca50]
            q[self._qr[1]] = anchor[self._iy_imep]
            t1 = time.perf_counter()
            self._Mstack.dot(q, out=self._buf)
            x_law = post[:n]
        else:
            if meas_ok:
                y = self._y
                y[self._iy_ca50] = CA50
                y[self._iy_imep] = IMEP
                post[:] = kf.correct(y - self._y0)
            else:
                post[:] = kf.skip_correct()
                self._status |= _BIT.MEAS_REJECTED
                self._msg += f"measurement rejected (CA50={CA50!r}, IMEP={IMEP!r}): filter update skipped; "
            target = self._b_tgt
            np.subtract(anchor, self._y0, out=target)
            if kf.offset_free:
                target -= post[n:]
            t1 = time.perf_counter()
            # the law acts on the state the command will meet: x(k|k) for d = 1, else x(k+d-1|k)
            x_law = post[:n] if self._pending is None else self._predict_through_delay(post[:n])
            (pssc if pssc is not None else self.dsmc).load_vectors(x_law, target)
        if delta is not None:
            (pssc if pssc is not None else self.dsmc).add_preview(delta)
        if pssc is not None and pssc.uses_last_input:
            pssc.add_last_input(self._u_last)   # u(k-1): the last command returned (PSSC+ move cost)
        kf.x_post = post
        return x_law, t1

    def _solve(self, x_law):
        """Stage 3: the law's solve from the vectors in place (DSMC: the vector is the command), the
        fallbacks if the PSSC fails.  Returns (command, admissible reference, whether the DSMC gave it)."""
        pssc = self.pssc
        if pssc is None:
            return self.dsmc.vector, self._b_tgt, True
        z, _, why, _ = pssc.solve_vectors()
        if z is None:
            return self._fallback(x_law, self._b_tgt, why)
        self._plan_z, self._plan, self._plan_pos = z, None, 0
        nU, m = self._nU, self._m
        self._y_adm_dev = y_adm = z[nU:nU + m]
        return z[:m], y_adm, False

    def _apply(self, u_dev, y_adm, from_dsmc, delta, E, solve_time, t0) -> ControllerOutput:
        """Stage 4: clip to the input box (Python floats; SATURATED for a DSMC command), predict with the
        command returned, report the admissible reference for the command's cycle in plant terms."""
        lo, hi = self._u_lo_l, self._u_hi_l
        u_cl = []
        sat = False
        for j, v in enumerate(u_dev.tolist()):
            if v < lo[j]:
                v, sat = lo[j], True
            elif v > hi[j]:
                v, sat = hi[j], True
            elif v != v:
                raise FloatingPointError("non-finite command")
            u_cl.append(v)
        if sat and from_dsmc:
            self._status |= _BIT.SATURATED
        self._u_last = u_dev = np.array(u_cl)
        self._filter_predict(u_dev)
        self.cycle += 1
        shifts = []                                      # Python floats: a handful of additions
        if delta is not None and not from_dsmc and self._Nl > 1:
            shifts.append(delta[self._m:2 * self._m].tolist())   # reported for the command's cycle: y~ + delta[1]
        if E is not None:                                # ... in plant terms: + e(u(k))
            shifts.append(E[self._Nl if from_dsmc else 1])   # the DSMC's: a steady target (E[1] if Nl = 1)
        if self.kf.offset_free:
            shifts.append(self._b_post[self._n:].tolist())
        if shifts:                                       # the published entries (_output's)
            y_adm = y_adm.tolist()
            ic, ii = self._iy_ca50, self._iy_imep
            for shift in shifts:
                y_adm[ic] += shift[ic]
                y_adm[ii] += shift[ii]
        return self._output(u_dev, y_adm, self._status, self._msg, solve_time, t0, law_reference=True)

    def _output(self, u_dev, y_adm_dev, status, msg, solve_time, t0, law_reference=False) -> ControllerOutput:
        """The published output; ``law_reference``: ``y_adm_dev`` is the law's admissible reference, published
        as far as the plant reaches it ("Published admissible reference"; the initial output and the held
        commands publish the last valid target as it is)."""
        iy_c, iy_i = self._iy_ca50, self._iy_imep
        ca = float(y_adm_dev[iy_c]) + self._y0f[0]
        im = float(y_adm_dev[iy_i]) + self._y0f[1]
        if not (math.isfinite(ca) and math.isfinite(im)):
            ca, im = float(self._ref_last[iy_c]), float(self._ref_last[iy_i])
        elif law_reference and self._reach is not None:
            last = self._reach_last
            ca, im = (last[2], last[3]) if ca == last[0] and im == last[1] else self._reachable(ca, im)
        xp = self.kf.x_post
        t_soc = float(xp[self._ix_t]) + self._x0t if self._ix_t is not None else math.nan
        p_soc = float(xp[self._ix_p]) + self._x0p if self._ix_p is not None else math.nan
        if not math.isfinite(t_soc):
            t_soc = self._x0t
        if not math.isfinite(p_soc):
            p_soc = self._x0p
        return ControllerOutput(float(u_dev[self._iu_soi]) + self._u0f[0], float(u_dev[self._iu_fq]) + self._u0f[1],
                                ca, im, t_soc, p_soc, status, solve_time,
                                msg[:-2] if msg else msg, time.perf_counter() - t0)



def operating_point_output(model: LinearModel, settings: ControllerSettings) -> ControllerOutput:
    """What a controller publishes before it exists (cheap: no terminal set).

    The operating-point command clipped to the input box, the operating-point
    output as admissible reference and x0 as the estimate: the values
    ``CycleController(model, settings).initial_output()`` gives.
    """
    u, y, x = model.u0, model.y0, model.x0
    it, ip = _index(model.states, "T_soc", None), _index(model.states, "P_soc", None)
    s = settings
    return ControllerOutput(min(max(float(u[_index(model.inputs, "SOI", 0)]), s.SOI_min), s.SOI_max),
                            min(max(float(u[_index(model.inputs, "FQ", 1)]), s.FQ_min), s.FQ_max),
                            float(y[_index(model.outputs, "CA50", 0)]), float(y[_index(model.outputs, "IMEP", 1)]),
                            math.nan if it is None else float(x[it]), math.nan if ip is None else float(x[ip]),
                            _BIT.OK, 0.0, "initial output, no step yet")
