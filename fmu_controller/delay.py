"""The loop delay of :class:`~fmu_controller.controller.CycleController` (``delay_cycles``), as the
mixin :class:`LoopDelay`: the queue of pending commands and the prediction through them.

Loop delay (``delay_cycles`` = d, default 1)
--------------------------------------------
The timing convention of :mod:`fmu_controller.controller` assumes that the command returned with y(k) is applied in
the very next cycle (one cycle of loop delay: a Gauss-Seidel master, plant
first).  A Jacobi master (Simulink, fmpy.ssp and most FMI tools: every FMU
steps from one snapshot of the outputs) applies it one cycle later: two
cycles of loop delay.  With ``delay_cycles = d`` the controller assumes that
the command returned now is applied d - 1 cycles later than the next cycle,
i.e. that the d - 1 commands it returned last are still pending (sent, not
yet applied), and the law acts on the state predicted through them::

    x(k|k)      = x(k|k-1) + M (y(k) - C x(k|k-1))          filter correction
    dx(0)       = x(k|k) - x(k-1|k-1)
    dx(j)       = A dx(j-1) + B (u(k+j-1) - u(k+j-2))        j = 1 .. d-1, u(k) .. u(k+d-2) pending,
    x(k+d-1|k)  = x(k|k) + dx(1) + ... + dx(d-1)             u(k-1) = the command applied before them
    u(k+d-1)    = law(x(k+d-1|k), y_d(k))
    x(k+1|k)    = A x(k|k) + B u(k)                          filter prediction with the command applied
                                                             in the cycle now running (oldest pending)

On the design model this incremental prediction equals the direct one,
``A^(d-1) x(k|k) + sum A^(d-2-j) B u(k+j)``.  It is used because the plant is
not the model: in steady state the direct prediction differs from x(k|k) by
the model's one-step residual (A - I) x(k|k) + B u, which moves the
steady-state offset of the loop (no offset-free mode, as in the paper);
the increments vanish in steady state, so the loop settles where the
Gauss-Seidel loop with d = 1 does (tests/test_delay.py: on the nonlinear plant the Jacobi loop
with d = 2 tracks like the Gauss-Seidel loop with d = 1, and better than with d = 1).

The pending commands start as d - 1 copies of the initial output's command
(what the FMU publishes before its first step), x(-1|-1) = operating point.
``d = 1`` is the timing convention's sequence, bit for bit (no queue; the fused fast route
of stage 2, controller.py "Structure of step()", is used only with d = 1).  Use ``d = 2`` under Jacobi
masters and ``d = 1`` under our Gauss-Seidel master: a loop delay longer
than assumed makes the law act on stale information (overshoot, slower
settling, more coupling error).
"""
from __future__ import annotations

import numpy as np


class LoopDelay:
    """Pending commands of :class:`~fmu_controller.controller.CycleController` (delay_cycles = d > 1) and the
    filter prediction with the command applied in the cycle now running."""

    def _reset_delay(self) -> None:
        """Delay bookkeeping (delay_cycles = d > 1; all None for d = 1): the d - 1 commands returned but
        not yet applied (deviation, oldest first), the command applied in the cycle that produced the
        last measurement and the posterior before the last correction (state part)."""
        if self._delay == 1:
            self._pending = self._u_applied = self._x_prev = None
            return
        self._pending = [self._u_last.copy() for _ in range(self._delay - 1)]
        self._u_applied = self._u_last.copy()
        self._x_prev = np.zeros(self._n)

    def _predict_through_delay(self, x):
        """x(k+d-1|k) from x(k|k) (deviation, n) through the pending commands, in increments
        (delay_cycles = d > 1; see "Loop delay" above)."""
        A, B = self._Ad, self._Bd
        dx = x - self._x_prev
        x_pred = x.copy()
        u_before = self._u_applied
        for u in self._pending:
            dx = A @ dx + B @ (u - u_before)
            x_pred += dx
            u_before = u
        return x_pred

    def _filter_predict(self, u_new) -> None:
        """kf.predict with the command applied in the cycle now running: ``u_new`` itself for
        delay_cycles = 1, else the oldest pending command (``u_new`` joins the queue)."""
        pending = self._pending
        if pending is None:
            self.kf.predict(u_new)
            return
        pending.append(np.array(u_new, dtype=float))
        self._u_applied = pending.pop(0)
        self._x_prev = self.kf.x_post[:self._n].copy()
        self.kf.predict(self._u_applied)
