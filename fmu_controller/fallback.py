"""The previous optimal plan of :class:`~fmu_controller.controller.CycleController` and what a step does
when it cannot use the law's command, as the mixin :class:`PlanFallback`: the shifted plan or the saturated
DSMC when the PSSC fails (FALLBACK_SHIFTED, FALLBACK_DSMC), the last command held when the estimate
becomes non-finite (ESTIMATE_RESET) or on an unexpected exception (INTERNAL_ERROR)."""
from __future__ import annotations

import numpy as np

from .settings import ControllerOutput
from .status import BIT as _BIT


class PlanFallback:
    """Plan bookkeeping, fallbacks and holds of :class:`~fmu_controller.controller.CycleController`."""

    def _current_plan(self):
        """Last optimal plan (deviation, N x m) or None (step() stores the raw QP solution)."""
        if self._plan is None and self._plan_z is not None:
            self._plan = self._plan_z[:self._nU].reshape(-1, self._m).copy()
            self._plan_z = None
        return self._plan

    def _fallback(self, x, target, why):
        """PSSC failed: the next move of the previous plan (FALLBACK_SHIFTED), else the saturated DSMC towards
        the last admissible reference, the target if none (FALLBACK_DSMC).  Returns (u, y_adm, from_dsmc)."""
        msg = f"PSSC failed ({why}); "
        plan = self._current_plan()
        if plan is not None and self._plan_pos + 1 < plan.shape[0]:
            self._plan_pos += 1
            self._status |= _BIT.FALLBACK_SHIFTED
            self._msg += msg + f"shifted previous plan, move {self._plan_pos}; "
            return plan[self._plan_pos], self._y_adm_dev, False
        self._plan = self._plan_z = None
        y_adm = self._y_adm_dev if self._y_adm_dev is not None else target
        self.dsmc.load_vectors(x, y_adm)
        self._status |= _BIT.FALLBACK_DSMC
        self._msg += msg + "saturated DSMC; "
        return self.dsmc.vector, y_adm, True

    def _hold_after_reset(self, t0) -> ControllerOutput:
        """The state estimate became non-finite: filter reset, no plan, the last command held."""
        self.kf.reset()
        self._plan = self._plan_z = None
        self._status |= _BIT.ESTIMATE_RESET
        self._msg += "state estimate non-finite: filter reset, command held; "
        u_dev = self._u_last
        self._filter_predict(u_dev)
        return self._output(u_dev, self._ref_last - self._y0, self._status, self._msg, 0.0, t0)

    def _hold_after_error(self, exc, solve_time, t0) -> ControllerOutput:
        """An unexpected exception inside step(): the last command held, the filter kept finite."""
        self._status |= _BIT.INTERNAL_ERROR
        self._msg += f"internal error {type(exc).__name__}: {exc}; command held; "
        u_dev = self._u_last
        try:
            kf = self.kf
            if not np.all(np.isfinite(kf.x_prior)):
                kf.reset()
            kf.x_post = kf.x_prior.copy()
            self._filter_predict(u_dev)
        except Exception:  # pragma: no cover
            self.kf.reset()
            self._reset_delay()
        return self._output(u_dev, self._ref_last - self._y0, self._status, self._msg, solve_time, t0)
