"""Stage 1 of :meth:`CycleController.step <fmu_controller.controller.CycleController.step>`: the
targets the law tracks (plausibility, preview trajectory, steady-state map corrections, the admissible
reference the PSSC publishes), as the mixin :class:`TargetStage`.

Preview (``preview`` = P, default 0; ``MAX_PREVIEW`` = 10)
----------------------------------------------------------
``step(..., CA50_preview, IMEP_preview)``: element j-1 is the target of cycle
k+1+j (j cycles after the command's target ``*_ref`` = y_d(k+1)).  With
P >= 1 the law gets the target trajectory::

    y_d(k)      = the target of the previous step (the cycle just measured; y_d(k+1) at the first step)
    y_d(k+1)    = CA50_ref/IMEP_ref
    y_d(k+1+j)  = preview j for j <= min(P, Nl - 1), then held     (Nl: PSSC N, DSMC 1)

(a preview value NaN or outside ``ref_*_range`` holds the target before it,
REF_REJECTED).  The DSMC uses Eq. 7 as printed (H(k) = y_d(k), H(k+1) =
y_d(k+1), dsmc.py), the PSSC the sliding variables along the trajectory and
the offset against y_d(k+N) (pssc.py "Preview"; where nothing binds its
command is the DSMC's).  P = 0, or constant targets, is bit for bit the law
without preview: H(k) = H(k+1) = y_d(k+1) over the whole horizon.
``CA50_adm``/``IMEP_adm`` report y~ shifted to the command's cycle, y~ +
y_d(k+1) - y_d(k+N).

Steady-state map (``steady_map``, default False; the PSSC+ preset True)
----------------------------------------------------------------------
With a model that carries the plant's steady-state map (steady_map.py, from
``rcci-cosim linearize``), its error e(u) = Y_ss(u) - y0 - K (u - u0), as the
correction c(k) = (1 - w) e(u(k-1)) + w e(u(k-2)) (w: the map's lag weights),
is taken off the measurement before the filter, y(k) - c(k), and off every
target of the law's horizon, y_d(k+i) - c(k+i), with u(k-1) the last command,
u(k-2) the one before and u(k), u(k+1), .. the previous optimal plan shifted
by one cycle (the last command without a plan; ``_map_errors``); the targets so shifted go through
the "Preview" machinery (projection onto the admissible set, anchor
y_d(k+Nl) - e), also with ``preview = 0`` (then all targets are y_d(k+1)), so
preview P and 0 still agree bit for bit at constant targets.  The reported
``*_adm`` add e back (plant terms).  A model without a map: no effect.

Published admissible reference (``CA50_adm``/``IMEP_adm``, every PSSC: also without ``steady_map``)
------------------------------------------------------------------------------------------------
With a model that carries the plant's steady-state map, the reference the law reports (y~, shifted as
above) is published only as far as the plant reaches it: inside the map's image of the input box
(steady_map.py ``reachable_polygon``) as it is, outside as the closest reachable output in the offset
cost's weighted L1 norm (polygon.py).  The law is unchanged: Eq. 20 decides on the linear model, which
may hold a target admissible that the plant cannot reach (Fig. 3's 9 CAD at 690 kPa needs SOI beyond
SOI_max on our plant); the published value then says what the plant gives at the bound.  The DSMC
publishes its target; a model without a map publishes y~ as it is; the initial output and the held commands
(status 32, 64) publish the last valid target as it is.
"""
from __future__ import annotations

from itertools import chain
from operator import add, sub

import numpy as np

from .polygon import Polygon
from .status import BIT as _BIT
from .steady_map import SteadyStateMap


class TargetStage:
    """The target stage of :class:`~fmu_controller.controller.CycleController` (its attributes, set up by
    its ``__init__``): y_d(k) .. y_d(k+Nl), the map's errors and the published admissible reference."""

    def _read_targets(self, CA50, IMEP, CA50_ref, IMEP_ref, CA50_preview, IMEP_preview):
        """Stage 1: plausibility of the measurement and the targets (the last valid reference held), the
        steady-state map's corrections and the target trajectory.  Returns (measurement valid, CA50, IMEP
        as the filter sees them, anchor y_d(k+Nl), preview delta or None, map errors E or None)."""
        # chained comparisons are False for NaN; TypeError for non-numbers
        a, b, c, d = self._meas_lims
        try:
            meas_ok = bool(a <= CA50 <= b and c <= IMEP <= d)
        except TypeError:
            meas_ok = False
        a, b, c, d = self._ref_lims
        try:
            ref_ok = bool(a <= CA50_ref <= b and c <= IMEP_ref <= d)
        except TypeError:
            ref_ok = False
        ref = self._ref_last
        npv = self._npv
        if npv:                                # y_d(k): the target of the cycle just measured
            prev = (float(ref[self._iy_ca50]), float(ref[self._iy_imep]))
        if ref_ok:
            ref[self._iy_ca50] = CA50_ref
            ref[self._iy_imep] = IMEP_ref
        else:
            self._status |= _BIT.REF_REJECTED
            self._msg = f"reference rejected (CA50_ref={CA50_ref!r}, IMEP_ref={IMEP_ref!r}): last valid held; "
        anchor, delta = ref, None
        E = None
        if self._ssm is not None:
            e_meas, E = self._map_errors()
            if meas_ok:                        # the filter sees y - e(u(k-1)) = C x + d
                CA50 = CA50 - float(e_meas[self._iy_ca50])
                IMEP = IMEP - float(e_meas[self._iy_imep])
            if not npv:                        # constant targets over the horizon, as without preview
                prev = (float(ref[self._iy_ca50]), float(ref[self._iy_imep]))
        if npv or E is not None:
            anchor, delta, bad = self._trajectory(prev, ref, CA50_preview, IMEP_preview, E)
            if bad:
                self._status |= _BIT.REF_REJECTED
                self._msg += f"preview target(s) {bad} rejected: previous target held; "
        return meas_ok, CA50, IMEP, anchor, delta, E

    def _map_errors(self):
        """Steady-state map (``steady_map``): the model's output correction (steady_map.py ``corrections``) for
        the measurement and E[i] for y(k+i), i = 0..Nl, of the law's horizon.  Inputs producing them: the last
        command for i = 0, then the previous optimal plan shifted by one cycle (its last move held; the last
        command where there is no plan); each with the input before it (the command before the last one for
        i = 0).  The measurement's: the command applied in its cycle (delay_cycles > 1: the oldest pending one,
        with itself as the one before).  Returns (e_meas, E), deviation outputs; consumes ``_u_before``."""
        Nl = self._Nl
        u_last = self._u_last.tolist()
        o0, o1 = self._u0l                       # the map's two inputs
        inputs = [(a + o0, b + o1) for a, b in (self._u_before.tolist(), u_last)]
        z, plan = self._plan_z, self._plan       # the plan: the last solution's moves, or _current_plan's copy
        flat = z[:self._nU].tolist() if z is not None else None if plan is None else plan.ravel().tolist()
        if flat is None:
            inputs += [inputs[1]] * Nl           # u(k), .., u(k+Nl-1)
        else:
            last, pos = len(flat) // 2 - 1, self._plan_pos
            for r in range(1 + pos, Nl + 1 + pos):
                r = 2 * (r if r < last else last)
                inputs.append((flat[r] + o0, flat[r + 1] + o1))
        E = self._ssm.corrections(inputs, self._map_known)   # E[i]: input u(k+i-1), the one before it u(k+i-2)
        self._map_known = self._ssm.second_error             # e(u(k-1)): next step's u(k-2)
        if self._pending is None:
            e_meas = E[0]
        else:                                    # the measured cycle's input is the oldest pending command
            a, b = self._u_applied.tolist()
            applied = (a + o0, b + o1)
            e_meas = self._ssm.corrections([applied, applied])[0]
        self._u_before = self._u_last            # for the next step: the command before the one returned now
        return e_meas, E

    def _trajectory(self, prev, ref, CA50_preview, IMEP_preview, E=None):
        """Targets y_d(k) .. y_d(k+Nl) (absolute) -> (anchor y_d(k+Nl), delta or None, rejected indices).

        y_d(k) = ``prev`` (CA50, IMEP; ``ref`` at the first step), y_d(k+1) = ``ref``, y_d(k+1+j) = preview
        j for j <= min(preview, Nl - 1), then held; a missing or implausible preview value holds the target
        before it.  ``delta`` = [y_d(k+i) - y_d(k+Nl), i = 0..Nl-1] (the law's ``add_preview``), None if
        all zero (constant targets: bit for bit the law without preview).  With the steady-state map's
        errors ``E`` (rows i = 0..Nl, ``_map_errors``) the targets are the model's, y_d(k+i) - E[i]: the
        anchor is y_d(k+Nl) - E[Nl] and each is projected onto the admissible set as it is.  The targets are
        one flat list of Python floats, y_d(k) .. y_d(k+Nl) in a row (model output order), each stage an
        elementwise ``map`` over it."""
        ic, ii = self._iy_ca50, self._iy_imep
        ref_row = ref.tolist()
        c1, i1 = ref_row[ic], ref_row[ii]
        c0, i0 = prev if self.cycle else (c1, i1)    # no past target before the first step
        P = self._pv_used
        pc, pi = CA50_preview[:P], IMEP_preview[:P]
        if E is None and c0 == c1 and i0 == i1 and len(pc) == P == len(pi) and all(v == c1 for v in pc) \
                and all(v == i1 for v in pi):
            return ref, None, []                     # constant over the horizon (the common case)
        p, Nl = len(ref_row), self._Nl
        traj = ref_row * (Nl + 1)
        traj[ic::p], traj[ii::p], bad = self._previewed(c0, i0, c1, i1, pc, pi)
        anchor = traj[Nl * p:] if E is None else list(map(sub, traj[Nl * p:], E[Nl]))
        if E is not None:                            # the model's targets
            traj = map(sub, traj, chain.from_iterable(E))
        if self.pssc is not None:   # PSSC: each target replaced by its admissible steady output (model terms, prior d)
            shift = (self._y0l if not self.kf.offset_free else
                     list(map(add, self._y0l, self.kf.x_prior[self._n:].tolist()))) * (Nl + 1)
            traj = self.pssc.admissible_points(map(sub, traj, shift))
        elif E is not None:
            traj = list(traj)
        dl = list(map(sub, traj, traj[Nl * p:] * Nl))
        return anchor, (np.array(dl) if any(dl) else None), bad

    def _previewed(self, c0, i0, c1, i1, pc, pi):
        """The CA50 and IMEP targets y_d(k) .. y_d(k+Nl) (lists) from y_d(k), y_d(k+1) and the previews ``pc``,
        ``pi`` (then held; a missing value holds the target before it, an implausible one too, its j listed as
        rejected).  Returns (CA50s, IMEPs, rejected j)."""
        ca, im, bad = [c0, c1], [i0, i1], []
        a, b, c, d = self._ref_lims
        for j, (v, w) in enumerate(zip(pc, pi), 1):
            try:
                ok = a <= v <= b and c <= w <= d
            except TypeError:
                ok = False
            if ok:
                ca.append(float(v))
                im.append(float(w))
            else:
                ca.append(ca[-1])
                im.append(im[-1])
                bad.append(j)
        held = self._Nl + 1 - len(ca)
        return ca + [ca[-1]] * held, im + [im[-1]] * held, bad

    def _reachable_outputs(self, model):
        """The plant's steady outputs over the input box on the model's map, as a Polygon in (CA50, IMEP)
        (absolute), where the PSSC publishes its admissible reference; None for the DSMC or a model without a
        map.  Also the offset cost's weights in that order."""
        if self.pssc is None:
            return None
        ssm = self._ssm if self._ssm is not None else SteadyStateMap.from_model(model)
        if ssm is None:
            return None
        order = [self._iy_ca50, self._iy_imep]
        self._reach_w = self.pssc.offset_weight[order]
        self._reach_wf = tuple(self._reach_w.tolist())
        return Polygon(ssm.reachable_polygon(model, self.u_min, self.u_max).vertices[:, order])

    def _reachable(self, ca: float, im: float) -> tuple:
        """The admissible reference (CA50, IMEP) to publish: as given where the plant reaches it on the model's
        map, else the closest reachable output in the offset cost's weighted L1 norm ("Published admissible
        reference"; ``_reach_wf``: its weights as Python floats); kept in ``_reach_last``, which ``_output`` reuses
        for the same point."""
        out = (ca, im) if self._reach.contains((ca, im)) else self._reach.closest_point(ca, im, *self._reach_wf)
        self._reach_last = (ca, im, *out)
        return out
