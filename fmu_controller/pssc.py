r"""Predictive second-order sliding control (PSSC), paper Eq. 18-20.

Problem solved every cycle (deviation variables of the linear model)::

    min_{U, y~, t}   ||W Xi||_2  (objective="socp")   or   ||W Xi||_2^2  (objective="qp")
                     + c' t  + eps (||y~ - y_d||^2 + ||t||^2)      (+ PSSC+'s rows Wt E, Wm dU, below)
    s.t.  x(i+1) = A x(i) + B u(i)                       (condensed: X = Phi x + Gamma U)
          u_min <= u(k+i) <= u_max,          i = 0..N-1
          y_min <= C x(k+i) <= y_max,        i = 1..N-1  (x(k+N) is covered by T ⊆ W_eq)
          [x(k+N); y~] in T                               (Eq. 17, terminal_set.py)
          -t <= y~ - y_d <= t                             (exact L1 offset: c't = ||y~ - y_d||_{1,c})

``W`` (``xi_weight``) and ``c`` (``offset_weight``) are diagonal output weights
(the paper has W = I, c = 1; see controller.py for the defaults). Eq. 20 as
printed is ``objective="socp"`` with ``W = c = 1`` (FMU parameters
``objective``, ``xi_weight_*``, ``offset_weight_*``; tested against an
independent Clarabel formulation of Eq. 20).  The tiny
``eps`` term (``reg``, default 1e-8) makes the Hessian positive definite, so
DAQP's fast path applies; it is zero at the DSMC solution, does not move
vertex solutions of the L1 problem and otherwise only breaks ties among
equally close admissible references (the one nearest in 2-norm wins).

Indexing (why Eq. 20 needs re-indexing)
---------------------------------------
``xi(i) = s(i+1) + beta s(i) = (GA + beta G) x(i) + GB u(i) - (I + beta) y~``
depends on ``x(i)`` and ``u(i)``.  The paper's ``Xi(k+1) = [xi(k+1) ... xi(k+N)]``
with ``U = [u(k) ... u(k+N-1)]`` needs ``u(k+N)`` for ``xi(k+N)``, which is not a
decision variable.  Closing it with the terminal law ``u(k+N) = K x(k+N) + L y~``
makes ``xi(k+N) = 0`` identically, so the paper's cost is
``||[xi(k+1) ... xi(k+N-1)]||``; for N = 1 that is empty, the cost reduces to
``||y~ - y_d||_1`` and ``u(k)`` is any input keeping ``[x(k+1); y~]`` in T: the
claimed "N = 1 without constraints is the DSMC" does NOT hold there.
This module uses ``Xi(k) = [xi(k) ... xi(k+N-1)]``, every term fixed by ``x(k)``
and ``U``.  For N = 1 and inactive constraints the cost
``||xi(k)|| + ||y~ - y_d||_1 >= 0`` is zero exactly at ``y~ = y_d``,
``u(k) = K x(k) + L y_d = u_eq(k)`` of Eq. 7 (``H(k) = H(k+1) = y_d``), unique
because ``GB`` is invertible: the PSSC is the DSMC (tested to 1e-6).
For any N, ``U = DSMC towards y~`` gives ``Xi = 0``, so the PSSC picks the
admissible ``y~`` closest to ``y_d`` whose DSMC trajectory is feasible and
deviates from the sliding dynamics only when constraints force it.
The shifted plan ``[u(k+1) ... u(k+N-1), K x(k+N) + L y~]`` is feasible at
``k+1`` (T invariant, T ⊆ W_eq) and its cost drops ``xi(k)``: recursive
feasibility and a non-increasing cost on the nominal model.

Preview (``delta``; controller.py ``preview`` >= 1)
---------------------------------------------------
Given the targets ``y_d(k) .. y_d(k+N)`` (``y_d(k)``: the target of the cycle
just measured, ``y_d(k+1)``: the command's, then the previewed ones), the
sliding variables follow them, shifted onto the admissible reference::

    r(k+i) = y~ + delta(i),   delta(i) = y_d(k+i) - y_d(k+N),  i = 0..N   (delta(N) = 0)
    s(i)   = C x(i) - r(i),   xi(i) = s(i+1) + beta s(i)
           = (GA + beta G) x(i) + GB u(i) - (I + beta) y~ - (delta(i+1) + beta delta(i))
    offset cost  c' |y~ - y_d(k+N)|,   [x(k+N); y~] in T   (unchanged)

So ``p = [x; y_d(k+N)]`` as before and the preview only adds the constant map
``Rd delta`` to the cost rows (``add_preview``: to f for the QP, to the cone's
offset for the SOCP).  Constant targets give ``delta = 0``: the problem, and
every bit of its vectors, is the one without preview.  The constraints do not
contain ``delta``: feasibility, the shifted-plan argument above and the
fallbacks are untouched; an inadmissible target is reached only as far as the
admissible ``y~`` (the whole previewed trajectory is shifted onto it, ending
at ``y~``).

Where nothing binds, the optimum is the DSMC with preview.  The plan
``u(k+i) = Eq. 7 with H(k+i) = r(k+i), H(k+i+1) = r(k+i+1)`` and
``y~ = y_d(k+N)`` makes every ``xi(k+i) = 0`` and the offset zero: cost 0,
the minimum of a sum of norms; it is unique (GB invertible fixes each
``u(k+i)`` from ``xi(k+i) = 0`` once ``y~`` is fixed, and any other ``y~``
pays ``c'|y~ - y_d(k+N)| > 0``).  Its first move is Eq. 7 with
``H(k) = y_d(k)``, ``H(k+1) = y_d(k+1)``: exactly what the DSMC with preview
(dsmc.py) commands.  Hence Eq. 20's cost, with or without preview, cannot make
the PSSC react to an upcoming step earlier than the DSMC: the paper's "reacts
faster ... takes into account the future information" can only come from
constraints that bind (tested: tests/test_controller_preview.py, PSSC = DSMC
to 1e-5 along random previewed targets, N = 1, 3, 5, QP and SOCP; closed loop
to 1e-8).

Tracking and move cost (PSSC+: ``track_weight`` = Wt, ``move_weight`` = Wm; 0 = Eq. 20)
-----------------------------------------------------------------------------------------
The cost rows ``R`` get the weighted tracking errors and input moves over the horizon::

    ||W Xi||^2 + ||Wt E||^2 + ||Wm dU||^2  (qp)   or   ||[W Xi; Wt E; Wm dU]||_2  (socp),   + c't
    E  = [e(k+1) .. e(k+N)],   e(k+i) = C x(k+i) - r(k+i),   r(k+i) = y~ + delta(i)
    dU = [u(k) - u(k-1), u(k+1) - u(k), .., u(k+N-1) - u(k+N-2)]

``r(k+i)`` is the previewed target ``y_d(k+i)`` itself where the target is
admissible (``y~ = y_d(k+N)``), else the trajectory shifted onto ``y~``.
``u(k-1)`` is the last command (deviation; the controller passes it,
``add_last_input``), so the move rows are ``Dz z + Du u(k-1)``: a constant
Hessian addition ``2 Dz' Wm^2 Dz`` on the U block and a linear term
``-2 Wm^2 u(k-1)`` on f's first move (the SOCP: an offset in the cone).
Weights 0 add no rows: the problem, bit for bit, is Eq. 20's.

``E = 0`` and ``Xi = 0`` coincide on the DSMC trajectory when ``y(k)`` is on
target and nothing binds: the tracking term alone changes nothing there (on
our plant every reachable step can be followed in one cycle, relative degree
one, so it does not anticipate).  The move term is what pays for moving
early: following a step in one cycle costs ``Wm^2 |du|^2``, splitting the
move over cycles before and after the step costs less and only adds
tracking error, so the optimum starts moving as soon as the step enters the
preview (N - 1 cycles ahead).  It trades tracking error for smaller moves,
never the other way round: on a relative-degree-one loop no anticipation can
make the tracking error smaller than the one-cycle response.  In steady state
(constant targets) ``dU = 0``: steady states and offsets are unchanged.
PSSC+ preset (psscplus_fmu.py, chosen by measuring fig2, fig4a and fig4b with ``rcci-cosim paper``):
``Wt = (1/CAD, 0.1/kPa)`` (scaled as ``W``), ``Wm = (0.03/CAD SOI, 0.2/mg FQ)``: the largest move
weights that keep every reachable segment's steady state on target, the SOI weight light enough
that SOI follows a load step with the steady-state map (steady_map.py).  The constraints do not
contain either term: feasibility, the shifted plan and the fallbacks are Eq. 20's (the non-increasing cost argued
above holds for Eq. 20's cost only).

Condensed form: ``Xi = Px x + PU U + Py y~``; with ``z = [U; y~; t]`` the QP is
``min 1/2 z'Hz + f'z, bl <= A z <= bu`` with H, A constant and f, bl, bu affine
in ``p = [x; y_d]``: all of them are one product ``M p + c`` per cycle.

Objective default: ``"qp"`` (||Xi||^2).  Both variants have the same minimisers
whenever the DSMC trajectory towards the chosen ``y~`` is feasible (Xi = 0)
and the same steady states (tested: closed-loop limits agree to ~1e-8); the QP
is solved by DAQP's dual active-set method to machine precision with warm
start (working set kept between cycles; N = 5: 14 variables, 10 bounds + 42 rows), while the
exact-norm SOCP needs an interior-point method (Clarabel, no warm start), far slower
(``benchmarks/controller.py``).  ``"socp"`` is kept for fidelity to Eq. 20.

Solvers: ``solver="daqp"`` calls a persistent ``daqp.Model`` directly (only the
vectors are updated, the working set is kept = warm start).  Any other name
is passed to ``qpsolvers.solve_problem`` (e.g. "proxqp", "clarabel", "osqp",
"highs", "piqp") with the previous solution as ``initvals`` (matrices converted
to CSC once for the sparse backends; qpsolvers still rebuilds the solver each
call, so these paths cost 0.4-2 ms).  OSQP (ADMM) struggles with this QP's
conditioning (~1e11, the y~ direction is only regularised by ``reg``) and may
hit its iteration limit; that is reported as a failed solve.  The SOCP uses the
Clarabel Python API directly, built once, ``update(q=, b=)`` per cycle
(``solver`` "clarabel", or the default "daqp" which is mapped to Clarabel).
"""
from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from . import pssc_condensing as condensing
from .polygon import Polygon
from .pssc_condensing import INF
from .pssc_solvers import SolverBackends
from .sliding import SlidingDesign
from .terminal_set import TerminalSet

__all__ = ["PSSC", "PSSCResult", "INF"]


class PSSCResult:
    """Outcome of one PSSC solve (deviation variables)."""

    __slots__ = ("ok", "u", "U", "y_tilde", "solver_status", "solve_time", "message", "obj")

    def __init__(self, ok, u, U, y_tilde, solver_status, solve_time, message="", obj=np.nan):
        self.ok = ok
        self.u = u
        self.U = U
        self.y_tilde = y_tilde
        self.solver_status = solver_status
        self.solve_time = solve_time
        self.message = message
        self.obj = obj


class PSSC(SolverBackends):
    """Condensed PSSC (Eq. 20) with constant matrices built once.

    Parameters
    ----------
    design : SlidingDesign (G = C, beta, K, L, A_eq).
    T : terminal set for w = [x; y~] (tracking_invariant_set with the same design/constraints).
    N : horizon (>= 1).
    u_lo, u_hi : input bounds (deviation), finite.
    y_lo, y_hi : output bounds (deviation), +-inf allowed.
    objective : "qp" (default, ||W Xi||^2) or "socp" (exact ||W Xi||_2, Clarabel).
    solver : "daqp" (default, direct API) or any installed qpsolvers backend name (QP only).
    xi_weight, offset_weight : positive diagonal weights W and c (length m).
    track_weight, move_weight : PSSC+'s Wt (length m, per output) and Wm (length m, per input), >= 0;
        None or 0: Eq. 20.  With a move weight > 0 (``uses_last_input``) call ``add_last_input``.
    reg : tie-breaking regularisation eps (>= 0; keep > 0 for DAQP).
    solver_options : extra keyword settings for the solver.

    The condensed problem (read-only; pssc_condensing.py)
    -----------------------------------------------------
    H, Ag : the QP's Hessian (None for the SOCP) and its general constraint rows.
    vector_map, vector_offset : the per-cycle vectors [f; bupper; blower; cone offset] = vector_map [x; y_d]
        + vector_offset (:meth:`load_vectors`).
    preview_map, last_input_map : what the preview delta and u(k-1) add to f (the SOCP: to the cone offset):
        :meth:`add_preview`, :meth:`add_last_input`.
    """

    def __init__(self, design: SlidingDesign, T: TerminalSet, N: int, u_lo, u_hi, y_lo, y_hi,
                 objective: str = "qp", solver: str = "daqp", xi_weight=None, offset_weight=None,
                 reg: float = 1e-8, solver_options: dict[str, Any] | None = None, track_weight=None,
                 move_weight=None) -> None:
        if not isinstance(N, (int, np.integer)) or isinstance(N, bool) or N < 1:
            raise ValueError(f"N must be an integer >= 1, got {N!r}")
        if objective not in ("qp", "socp"):
            raise ValueError(f"objective must be 'qp' or 'socp', got {objective!r}")
        self.design = design
        self.T = T
        self.N = int(N)
        self.objective = objective
        self.solver = str(solver).lower()
        self.solver_options = dict(solver_options or {})
        n, m = design.n, design.m
        self.n, self.m = n, m
        self.u_lo = np.asarray(u_lo, float).reshape(m)
        self.u_hi = np.asarray(u_hi, float).reshape(m)
        self.y_lo = np.asarray(y_lo, float).reshape(m)
        self.y_hi = np.asarray(y_hi, float).reshape(m)
        self._set_weights(xi_weight, offset_weight, track_weight, move_weight, reg)
        if T.dim != n + m:
            raise ValueError(f"terminal set has dimension {T.dim}, expected n + m = {n + m}")
        self._build_problem()
        self._z_prev: np.ndarray | None = None
        self._Y_rows = self._Y_vertices = None   # admissible steady outputs (admissible_target)
        self._setup_solver()

    def _set_weights(self, xi_weight, offset_weight, track_weight, move_weight, reg) -> None:
        """Check and keep W, c (positive; default 1), Wt, Wm (>= 0; default 0) and eps (>= 0)."""
        m = self.m
        W = np.ones(m) if xi_weight is None else np.asarray(xi_weight, float).reshape(m)
        c = np.ones(m) if offset_weight is None else np.asarray(offset_weight, float).reshape(m)
        Wt = np.zeros(m) if track_weight is None else np.asarray(track_weight, float).reshape(m)
        for nm, v in (("xi_weight", W), ("offset_weight", c)):
            if not (np.all(np.isfinite(v)) and np.all(v > 0)):
                raise ValueError(f"{nm} must be positive and finite, got {v.tolist()}")
        if not (np.all(np.isfinite(Wt)) and np.all(Wt >= 0)):
            raise ValueError(f"track_weight must be finite and >= 0, got {Wt.tolist()}")
        Wm = np.zeros(m) if move_weight is None else np.asarray(move_weight, float).reshape(m)
        if not (np.all(np.isfinite(Wm)) and np.all(Wm >= 0)):
            raise ValueError(f"move_weight must be finite and >= 0, got {Wm.tolist()}")
        self.track_weight, self.move_weight = Wt, Wm
        if not (np.isfinite(reg) and reg >= 0):
            raise ValueError(f"reg must be finite and >= 0, got {reg!r}")
        self.xi_weight, self.offset_weight, self.reg = W, c, float(reg)

    def _build_problem(self) -> None:
        """The condensed problem (pssc_condensing.py): predictions, cost rows, constraints, objective and the
        one affine map of the per-cycle vectors with their storage."""
        N, n, m = self.N, self.n, self.m
        pred = condensing.prediction(self.design, N)
        self.Phi, self.Gamma, self.Px, self.PU, self.Py = pred
        self.nU = nU = N * m
        self.nz, self.nd = nU + 2 * m, N * m
        cost = condensing.cost_rows(self.design, N, pred, self.xi_weight, self.track_weight, self.move_weight)
        self.Rz, self.Rd = cost.Rz, cost.Rd
        self.n_cost_rows = cost.Rz.shape[0]
        self.uses_last_input = bool(np.any(self.move_weight > 0))
        cons = condensing.constraints(self.design, self.T, N, pred, self.y_lo, self.y_hi)
        self.Ag = cons.Ag
        self.n_rows, self.n_output_rows, self.n_terminal_rows = cons.Ag.shape[0], cons.n_output_rows, self.T.n_rows
        obj = condensing.objective(self.objective, n, m, nU, cost, self.reg, self.offset_weight)
        self.H = obj.H
        self.vector_map, self.vector_offset, self._nf, self._nb = condensing.vector_map(obj, cons, self.u_lo,
                                                                                         self.u_hi, N)
        self._p = np.zeros(n + m)
        self._v = np.zeros(self.vector_map.shape[0])
        self.bind_vectors(self._v)
        # preview: the vectors' delta part (f for the QP, the cone offset for the SOCP) and their u(k-1) part
        self.preview_map = np.ascontiguousarray(obj.Md if obj.Md is not None else cost.Rd)
        self.last_input_map = np.ascontiguousarray(obj.Mu if obj.Mu is not None else cost.Ru)
        self._dv_part = np.zeros(self.preview_map.shape[0])     # its product (np.dot into it: no new array)
        self._last_input_entries = [(j, i, c) for j, row in enumerate(self.last_input_map.tolist())
                                    for i, c in enumerate(row) if c != 0.0]

    @property
    def qp_vectors(self):
        """The per-cycle vectors (f, bupper, blower) as the solver is handed them (views into the bound
        buffer: the next cycle's overwrite them)."""
        return self._f, self._bu, self._bl

    @property
    def last_solution(self):
        """The last accepted solution z = [U; y~; t] (deviation; the warm start of the next solve), or None."""
        return self._z_prev

    def bind_vectors(self, v) -> None:
        """Keep the per-cycle vectors [f; bupper; blower] in ``v`` from now on (e.g. a slice of the
        controller's fused buffer, which one product fills); the current contents are copied."""
        v[:] = self._v
        nf, nb = self._nf, self._nb
        self._v, self._f, self._bu, self._bl = v, v[:nf], v[nf:nf + nb], v[nf + nb:nf + 2 * nb]
        self._sb = v[nf + 2 * nb:]
        self._dv = self._f if self.objective == "qp" else self._sb   # what the preview moves

    def load_vectors(self, x, y_d, delta=None) -> None:
        """Write the per-cycle vectors (f, bupper, blower; :attr:`qp_vectors`) for the state ``x`` and the
        target ``y_d`` = y_d(k+N) (deviation), with the preview ``delta`` (:meth:`add_preview`; None: none):
        one affine map of [x; y_d]."""
        p = self._p
        p[:self.n] = x
        p[self.n:] = y_d
        np.dot(self.vector_map, p, out=self._v)
        self._v += self.vector_offset
        if delta is not None:
            self.add_preview(delta)

    def add_preview(self, delta) -> None:
        """Add the preview part to the per-cycle vectors in place: ``delta`` = [y_d(k+i) - y_d(k+N),
        i = 0..N-1] (N m, deviation differences; see "Preview" in the module docstring).  A zero
        ``delta`` leaves the vectors bit for bit as without preview."""
        part = self._dv_part
        np.dot(self.preview_map, np.asarray(delta, float), out=part)
        self._dv += part

    def add_last_input(self, u_prev) -> None:
        """Add the input-move part ``last_input_map @ u_prev`` to the per-cycle vectors in place: ``u_prev`` =
        u(k-1), the command applied before u(k) (deviation; the last one returned).  Needed only if
        ``uses_last_input`` (a move weight > 0); the vectors are otherwise independent of it.  The map's non-zero
        entries are added one by one as Python floats: where no row has two (the move cost's map, which moves
        each first-move entry of f by one input) the same bits as adding the product."""
        u, dv = np.asarray(u_prev, float).tolist(), self._dv
        for j, i, c in self._last_input_entries:
            dv[j] += c * u[i]

    def solve(self, x, y_d, delta=None, u_prev=None) -> PSSCResult:
        """Solve Eq. 20 for the state estimate ``x`` and the target ``y_d`` = y_d(k+N) (deviation), with
        the previewed targets ``y_d(k+i) = y_d + delta[i]`` (i = 0..N-1; None: constant targets) and the
        last command ``u_prev`` = u(k-1) (deviation; used with a move weight, None: the operating point)."""
        t0 = time.perf_counter()
        self.load_vectors(x, y_d, delta)
        if self.uses_last_input and u_prev is not None:
            self.add_last_input(u_prev)
        z, status, msg, obj = self.solve_vectors()
        dt = time.perf_counter() - t0
        if z is None:
            return PSSCResult(False, None, None, None, status, dt, msg)
        nU, m = self.nU, self.m
        return PSSCResult(True, z[:m], z[:nU].reshape(self.N, m), z[nU:nU + m], status, dt, msg, obj)

    def solve_vectors(self):
        """Solve with the per-cycle vectors already in place (:meth:`load_vectors` or a product into the buffer
        given to ``bind_vectors``).  Returns ``(z, solver_status, message, obj)``,
        ``z = [U; y~; t]`` or None if the solve failed or returned non-finite values."""
        z, status, ok, msg, obj = self._solve_impl()
        if ok and not math.isfinite(z.dot(z)):
            ok, msg = False, "solver returned non-finite values"
        if not ok:
            return None, status, msg, obj
        self._z_prev = z
        return z, status, msg, obj

    def get_state(self) -> dict:
        """Solver warm start as plain data: the previous solution (initial values of the
        qpsolvers backends) and Clarabel's update flag.

        DAQP's warm start (the working set and its factorization, kept inside its
        workspace between solves) cannot be read from Python. To make a saved state
        restore exactly, saving resets it to a cold start (empty working set), here and
        in :meth:`set_state`: the solve after a save then starts cold in the live
        instance and in every restored one alike. Consequence: the solve after a save
        takes a few more DAQP iterations and may differ at rounding level (measured
        2e-13 in SOI/FQ) from a run in which no state was saved; restoring is exact.
        """
        self._cold_start()
        return {"z_prev": None if self._z_prev is None else self._z_prev.tolist(),
                "cl_update_ok": bool(getattr(self, "_cl_update_ok", True))}

    def set_state(self, state: dict) -> None:
        """Restore :meth:`get_state`'s result (ValueError on a wrong size, nothing changed)."""
        z = self.check_state(state)
        self._z_prev = z
        if hasattr(self, "_cl_update_ok"):
            self._cl_update_ok = bool(state["cl_update_ok"])
        self._cold_start()

    def check_state(self, state: dict):
        """The previous solution (array or None) of a :meth:`get_state` result, or ValueError."""
        z = state["z_prev"]
        if z is not None:
            z = np.array(z, dtype=float)
            if z.shape != (self.nz,):
                raise ValueError(f"PSSC warm start has {z.shape} values, expected ({self.nz},)")
        bool(state["cl_update_ok"])
        return z

    @property
    def admissible_set(self) -> tuple:
        """Y = {y : F y <= f} (deviation outputs), the steady outputs of T (``[Mx y; y]`` in T), as (F, f)."""
        if self._Y_rows is None:
            self._admissible_polygon()
        return self._Y_rows

    @property
    def admissible_polygon(self):
        """Y as a :class:`~fmu_controller.polygon.Polygon` (ordered vertices, edges), None where it is none
        (m != 2, or an empty or flat set: inradius up to 1e-9)."""
        if self._Y_rows is None:
            self._admissible_polygon()
        return None if self._Y_vertices is None else self._Y_polygon

    def admissible_target(self, y_d) -> np.ndarray:
        """The admissible steady output closest to ``y_d`` (deviation) in ``c``-weighted L1: ``y_d``
        itself if ``[Mx y_d; y_d]`` is in T, else the minimiser of ``c'|y - y_d|`` over the polygon
        Y = {y : [Mx y; y] in T} (m = 2), the L1 analogue of the offset cost's choice of y~.

        Exact and cheap (polygon.py ``closest_on_boundary``: the vertices and the edges' crossings of the
        horizontal and vertical lines through ``y_d`` are compared).  The polygon's vertices are computed
        once (first call)."""
        y = np.asarray(y_d, float)
        if self._Y_rows is None:
            self._admissible_polygon()
        if self._Y_vertices is None:      # no polygon (m != 2 or an empty set): leave the target
            return y
        return np.array(self.admissible_points([float(y[0]), float(y[1])]))

    def admissible_targets(self, Y) -> np.ndarray:
        """:meth:`admissible_target` of every row of ``Y`` (deviation outputs): :meth:`admissible_points` as an
        array."""
        Y = np.asarray(Y, float)
        return np.array(self.admissible_points(Y.ravel().tolist()), dtype=float).reshape(Y.shape)

    def admissible_points(self, values) -> list:
        """:meth:`admissible_target` of consecutive targets (deviation outputs), given and returned as one flat
        list of Python floats, m per target.  A target (y0, y1) is admissible if ``F y <= f + 1e-9`` on the rows
        of F that bound the polygon Y (``_Y_bounds``: those through its vertices, the others implied by them),
        else projected (a cycle has a handful of targets)."""
        if self._Y_rows is None:
            self._admissible_polygon()
        if self._Y_vertices is None:    # no polygon (m != 2 or an empty set): leave the targets
            return list(values)
        bounds, closest = self._Y_bounds, self._Y_polygon.closest_point
        w0, w1 = self._offset_weight_pair
        out = []
        pairs = iter(values)
        for y0, y1 in zip(pairs, pairs):
            for a, b, limit in bounds:
                if a * y0 + b * y1 > limit:
                    out += closest(y0, y1, w0, w1)
                    break
            else:
                out += (y0, y1)
        return out

    def _admissible_polygon(self) -> None:
        """Rows and ordered vertices of Y = {y : (F_x Mx + F_y) y <= f} (the steady states of T)."""
        n = self.n
        F = self.T.F[:, :n] @ self.design.Mx + self.T.F[:, n:]
        f = self.T.f
        self._Y_rows = (F, f)
        self._Y_vertices = None
        if self.m != 2:
            return
        try:
            from scipy.optimize import linprog
            from scipy.spatial import HalfspaceIntersection
            # Chebyshev centre: max r s.t. F y + r ||F_i|| <= f
            norms = np.linalg.norm(F, axis=1)
            res = linprog(np.r_[0.0, 0.0, -1.0], A_ub=np.hstack([F, norms[:, None]]), b_ub=f,
                          bounds=[(None, None), (None, None), (0, None)], method="highs")
            if res.status != 0 or res.x[2] <= 1e-9:
                return
            hs = HalfspaceIntersection(np.hstack([F, -f[:, None]]), res.x[:2])
            V = hs.intersections
            ang = np.arctan2(V[:, 1] - res.x[1], V[:, 0] - res.x[0])
            self._Y_polygon = Polygon(V[np.argsort(ang)])
            self._offset_weight_pair = tuple(self.offset_weight.tolist())
            self._Y_vertices = self._Y_polygon.vertices
            gap = np.abs(F @ self._Y_vertices.T - f[:, None]).min(axis=1)        # each row at its nearest vertex
            bounding = gap <= 1e-7 * (1.0 + np.abs(f))
            self._Y_bounds = [(a, b, limit) for (a, b), limit in zip(F[bounding].tolist(), (f[bounding] + 1e-9).tolist())]
        except Exception:                 # scipy's qhull failing leaves the targets as they are
            self._Y_vertices = None

    # ------------------------------------------------------------------ helpers
    def predict(self, x, U) -> np.ndarray:
        """Predicted states x(k) .. x(k+N) ((N+1) x n) for a plan U (N x m)."""
        X = self.Phi @ np.asarray(x, float) + self.Gamma @ np.asarray(U, float).reshape(-1)
        return X.reshape(self.N + 1, self.n)

    def xi_sequence(self, x, U, y_tilde, delta=None) -> np.ndarray:
        """Xi = [xi(k) ... xi(k+N-1)] (N x m), unweighted; sliding variables on the reference
        trajectory r(k+i) = y~ + delta[i] (delta[N] = 0; None: constant r = y~)."""
        Xi = self.Px @ np.asarray(x, float) + self.PU @ np.asarray(U, float).reshape(-1) + \
            self.Py @ np.asarray(y_tilde, float)
        if delta is not None:
            Xi = Xi + (self.Rd[:self.nU] / np.tile(self.xi_weight, self.N)[:, None]) @ np.asarray(delta, float)
        return Xi.reshape(self.N, self.m)
