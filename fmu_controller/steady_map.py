"""The plant's steady-state map and the design model's error on it (PSSC+ ``steady_map``).

The linear design model (linear_model.py) is exact only near its operating
point: its steady output for a constant input u is ``y0 + K (u - u0)``,
``K = C (I - A)^-1 B``.  Identified at one load, it is wrong at another
(our plant: 0.5 CAD of CA50 between 560 and 680 kPa), so an offset-free
filter that has learnt the disturbance at one load predicts the wrong
disturbance after a load step, and CA50 moves by that much until the filter
has learnt again.  The map removes that part of the
error before the filter sees it:

    Y_ss(u)  steady plant output at constant input u (measured through FMI on a grid,
             ``rcci-cosim linearize``; bilinear in between, inputs clipped to the grid)
    e(u)   = Y_ss(u) - y0 - K (u - u0)              the model's steady-state error at u
    y(k)   = C x(k) + d(k) + W1 e(u(k-1)) + W2 e(u(k-2))     the output model of the controller

``u(k-1)`` is the input applied in the cycle that produced ``y(k)``, ``u(k-2)``
the one before; ``W1 = I - W2`` and ``W2 = diag(w)`` per output, the "lag
weights", so the steady state is the map's.  The error appears partly in the
cycle of the new input and partly one cycle later (the residual gas of that
cycle): ``rcci-cosim linearize`` fits ``w`` in [0, 1] from a run of random
levels over the map's box (our plant: 0.38 for CA50, 0.25 for IMEP; a map
without weights: w = 0).  The controller (controller.py "Steady-state map") subtracts
the correction from the measurement before the filter and from every target along the
horizon, with the inputs of the previous plan as the inputs ahead: the
optimum then meets each target on the map's prediction of the output at the
inputs it plans, and the filter's d(k) is only what the map misses.  In
steady state at constant targets the planned and the applied inputs agree,
so the offset-free loop settles on the target exactly, as without the map.

JSON (key ``steady_state_map`` of the model file; files without it load as before)::

    {"inputs": ["SOI", "FQ"], "outputs": ["CA50", "IMEP"],
     "grid": {"SOI": [...], "FQ": [...]},            increasing values, absolute units
     "values": {"CA50": [[...]], "IMEP": [[...]]},   values[y][i][j] at (grid[in0][i], grid[in1][j])
     "lag_weights": {"CA50": [1 - w, w], ...},        optional (default [1, 0])
     ...}                                             (identification settings, kept as they are)
"""
from __future__ import annotations

import math
from bisect import bisect_right
from typing import Any, Optional

import numpy as np

from .polygon import Polygon

__all__ = ["SteadyStateMap", "MAP_KEY"]

#: the model file's key holding the map
MAP_KEY = "steady_state_map"


class SteadyStateMap:
    """Bilinear interpolant of the design model's steady-state error ``e(u)`` (two inputs, two outputs: the
    controller's, which has as many outputs as inputs).

    ``grids``: the grid values of each model input (increasing, absolute units); ``E``: the error
    ``e`` at the grid nodes, shape (len(grids[0]), len(grids[1]), 2), model output order; ``lag``: the
    lag weight w per output (default 0: the input of the cycle alone).
    """

    def __init__(self, grids, E, lag=None) -> None:
        self.grids = [np.asarray(g, float) for g in grids]
        self.E = np.asarray(E, float)
        self.lag = np.zeros(self.E.shape[-1]) if lag is None else np.asarray(lag, float).reshape(-1)
        if self.lag.shape != self.E.shape[-1:] or not np.all((self.lag >= 0) & (self.lag <= 1)):
            raise ValueError(f"steady-state map: lag weights must be one per output in [0, 1], got {self.lag}")
        if len(self.grids) != 2 or self.E.shape != (*(len(g) for g in self.grids), 2):
            raise ValueError(f"steady-state map: a grid of two inputs with the values of two outputs at every "
                             f"node, got grids of {[len(g) for g in self.grids]} points and values of shape "
                             f"{self.E.shape}")
        for g in self.grids:
            if len(g) < 2 or not np.all(np.diff(g) > 0) or not np.all(np.isfinite(g)):
                raise ValueError(f"steady-state map: grid values must be finite and increasing, got {g.tolist()}")
        if not np.all(np.isfinite(self.E)):
            raise ValueError("steady-state map: values must be finite")
        self._lo = np.array([g[0] for g in self.grids])
        self._hi = np.array([g[-1] for g in self.grids])
        # per cell (i, j): e = C0 + s C1 + t C2 + s t C3, s, t in [0, 1] the position inside the cell
        E = self.E
        self._C = np.stack([E[:-1, :-1], E[1:, :-1] - E[:-1, :-1], E[:-1, 1:] - E[:-1, :-1],
                            E[1:, 1:] - E[1:, :-1] - E[:-1, 1:] + E[:-1, :-1]], axis=2)
        self._inner = [g[1:-1].copy() for g in self.grids]       # bisected: the cell index
        self._left = [g[:-1].copy() for g in self.grids]
        self._inv_width = [1.0 / np.diff(g) for g in self.grids]
        # the same as Python floats and lists: a cycle evaluates a handful of inputs, cheaper without arrays
        self._bounds = (float(self._lo[0]), float(self._hi[0]), float(self._lo[1]), float(self._hi[1]))
        # [i][j] = (c0, c1, c2, c3 of output 0, the same of output 1)
        self._cells = [[(*c0c3[0], *c0c3[1]) for c0c3 in (list(zip(*cell)) for cell in row)] for row in self._C.tolist()]
        self._grid_lists = tuple((g.tolist(), left.tolist(), iw.tolist())
                                 for g, left, iw in zip(self._inner, self._left, self._inv_width))
        self._lag_list = self.lag.tolist()

    @classmethod
    def from_model(cls, model) -> Optional["SteadyStateMap"]:
        """The map of ``model`` (a LinearModel) as its error ``e``, or None if the model has no map.
        ValueError if the map does not fit the model (other inputs or outputs, bad grid)."""
        d: Any = model.meta.get(MAP_KEY)
        if d is None:
            return None
        try:
            grids = [d["grid"][name] for name in model.inputs]
            values = np.stack([np.asarray(d["values"][name], float) for name in model.outputs], axis=-1)
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{MAP_KEY}: needs grid values of the inputs {model.inputs} and values of the "
                             f"outputs {model.outputs} ({type(exc).__name__}: {exc})") from None
        if values.ndim != 3:
            raise ValueError(f"{MAP_KEY}: values must be matrices over the grid, got shape {values.shape[:-1]}")
        g0, g1 = (np.asarray(g, float) for g in grids)
        U0, U1 = np.meshgrid(g0, g1, indexing="ij")
        du = np.stack([U0 - model.u0[0], U1 - model.u0[1]], axis=-1)
        linear = model.y0 + du @ model.dc_gain().T       # the model's steady output at every node
        weights = d.get("lag_weights") or {}
        try:
            lag = [float(weights[name][1]) if name in weights else 0.0 for name in model.outputs]
        except (TypeError, ValueError, IndexError) as exc:
            raise ValueError(f"{MAP_KEY}: lag_weights must be [1 - w, w] per output ({exc})") from None
        return cls([g0, g1], values - linear, lag)

    def error(self, U) -> np.ndarray:
        """``e(u)`` for the rows of ``U`` (absolute inputs, shape (r, 2)): (r, p); inputs outside the grid are
        clipped to it (the error at the nearest edge)."""
        rows = np.asarray(U, float).reshape(-1, 2).tolist()
        return np.array(self._errors(rows), dtype=float).reshape(len(rows), self.E.shape[-1])

    def _errors(self, inputs, known=None) -> list:
        """``e`` at each absolute input (u, v) of ``inputs``, clipped to the grid, as a pair of floats:
        ``C0 + s C1 + t (C2 + s C3)`` of its cell, s and t its position inside the cell.  An input equal to the
        one before it (as floats) reuses its error, the first one that of ``known`` = (input, error), an input evaluated
        before (the same input gives the same bits).  A cycle evaluates a handful: Python floats, written out
        for the two outputs."""
        lo0, hi0, lo1, hi1 = self._bounds
        (inner0, left0, iw0), (inner1, left1, iw1) = self._grid_lists
        cells = self._cells
        out = []
        (u_before, v_before), e = known if known is not None else ((math.nan, math.nan), None)
        for u, v in inputs:
            if u != u_before or v != v_before:
                u_before, v_before = u, v
                u = lo0 if u < lo0 else hi0 if u > hi0 else u
                v = lo1 if v < lo1 else hi1 if v > hi1 else v
                i = bisect_right(inner0, u)
                j = bisect_right(inner1, v)
                s = (u - left0[i]) * iw0[i]
                t = (v - left1[j]) * iw1[j]
                a0, a1, a2, a3, b0, b1, b2, b3 = cells[i][j]
                e = (a0 + s * a1 + t * (a2 + s * a3), b0 + s * b1 + t * (b2 + s * b3))
            out.append(e)
        return out

    def reachable_polygon(self, model, u_lo, u_hi) -> Polygon:
        """The plant's steady outputs over the input box ``[u_lo, u_hi]`` (absolute, ``model``'s input order),
        as a Polygon of absolute outputs (``model``'s output order): the image of the box's boundary under
        ``Y_ss(u) = y0 + K (u - u0) + e(u)``.  Exact for the bilinear map: along a box edge one input is
        fixed, so ``Y_ss`` is linear between the grid lines, and the vertices are the box's corners and the
        grid lines' crossings of its edges.  The image of the boundary bounds the image of the box where the
        map is one-to-one on the box (each input moving mainly its own output, as on our plant)."""
        lo, hi = np.asarray(u_lo, float), np.asarray(u_hi, float)

        def knots(i):                       # the edge's breakpoints along input i, from lo to hi
            g = self.grids[i]
            return np.r_[lo[i], g[(g > lo[i]) & (g < hi[i])], hi[i]]

        a, b = knots(0), knots(1)
        U = np.vstack([np.c_[a, np.full_like(a, lo[1])], np.c_[np.full_like(b, hi[0]), b][1:],
                       np.c_[a[::-1], np.full_like(a, hi[1])][1:], np.c_[np.full_like(b, lo[0]), b[::-1]][1:-1]])
        Y = model.y0 + (U - model.u0) @ model.dc_gain().T + self.error(U)
        return Polygon(Y)

    def corrections(self, inputs, known=None) -> list:
        """The output corrections ``(1 - w) e(u_i) + w e(u_(i-1))`` of consecutive cycles: ``inputs`` = the
        absolute inputs u_0, u_1, .. of cycles in order (pairs of floats); returns one list of p floats (model
        output order) per cycle after the first.  ``known`` = (input, error) of an input evaluated before,
        reused for an equal first input (``_errors``); the error of u_1 is kept in :attr:`second_error` as
        such a pair (the next cycle's first input is this one's second)."""
        errors = self._errors(inputs, known)
        self.second_error = (tuple(inputs[1]), errors[1])
        w0, w1 = self._lag_list
        out = []
        b0, b1 = errors[0]
        for a0, a1 in errors[1:]:
            out.append([a0 + w0 * (b0 - a0), a1 + w1 * (b1 - a1)])
            b0, b1 = a0, a1
        return out
