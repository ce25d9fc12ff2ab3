"""The PSSC's solver back-ends (pssc.py "Solvers"): set up once from the constant matrices, then per cycle
handed the vectors f, bupper, blower (and the SOCP's cone offset) that ``PSSC.load_vectors`` wrote.

* ``"daqp"`` (QP): a persistent ``daqp.Model``; only the vectors are updated, so its working set is kept
  between cycles (warm start);
* any other qpsolvers backend (QP): ``qpsolvers.solve_problem`` with the previous solution as initial values
  (the two-sided general rows stacked one-sided, matrices converted to CSC once for the sparse backends);
* Clarabel (SOCP): built once, ``update(q=, b=)`` per cycle (rebuilt where the installed version cannot update).
"""
from __future__ import annotations

from typing import Any

import numpy as np

from .pssc_condensing import INF

__all__ = ["SolverBackends", "backend_defaults"]


class SolverBackends:
    """The solver set-up and solves of :class:`fmu_controller.pssc.PSSC` (its base class: they read the
    problem's matrices and per-cycle vectors from it and keep the solver objects there, ``_daqp``, ``_cl``)."""
    # ------------------------------------------------------------------ solvers
    def _setup_solver(self) -> None:
        nU = self.nU
        if self.objective == "qp":
            if self.solver == "daqp":
                import daqp
                self._daqp = daqp.Model()
                self.load_vectors(np.zeros(self.n), np.zeros(self.m))
                ef, _ = self._daqp.setup(self.H, self._f.copy(), self.Ag, self._bu.copy(), self._bl.copy(),
                                         np.zeros(self._nb, dtype=np.intc))
                if ef < 0:
                    raise RuntimeError(f"DAQP setup failed (exitflag {ef})")
                if self.solver_options:
                    self._daqp.settings = dict(self.solver_options)
                self._solve_impl = self._solve_daqp
            else:
                import qpsolvers
                if self.solver not in qpsolvers.available_solvers:
                    raise ValueError(f"solver {self.solver!r} is not installed; available qpsolvers backends: "
                                     f"{qpsolvers.available_solvers}")
                # one-sided stacking of the two-sided general rows (pattern is constant)
                bu_g = self.vector_offset[self._nf + nU:self._nf + self._nb]
                bl_g = self.vector_offset[self._nf + self._nb + nU:self._nf + 2 * self._nb]
                self._up_idx = np.flatnonzero(bu_g < INF / 2)
                self._lo_idx = np.flatnonzero(bl_g > -INF / 2)
                self._G = np.vstack([self.Ag[self._up_idx], -self.Ag[self._lo_idx]])
                self._Hq = self.H
                self.solver_options = {**backend_defaults(self.solver), **self.solver_options}
                if self.solver in qpsolvers.sparse_solvers and self.solver not in qpsolvers.dense_solvers:
                    import scipy.sparse as sp   # convert once, not on every call
                    self._G = sp.csc_matrix(self._G)
                    self._Hq = sp.csc_matrix(self.H)
                self._solve_impl = self._solve_qpsolvers
        else:
            import clarabel
            import scipy.sparse as sp
            self._clarabel = clarabel
            self._sp = sp
            if self.solver not in ("clarabel", "daqp"):
                raise ValueError(f"objective 'socp' is solved with Clarabel only, got solver={self.solver!r}")
            self._build_clarabel()
            self._solve_impl = self._solve_clarabel


    def _build_clarabel(self) -> None:
        sp, clarabel = self._sp, self._clarabel
        nz, nU, m = self.nz, self.nU, self.m
        nzt = nz + 1
        # nonnegative rows: U <= u_hi, -U <= -u_lo, general rows (finite sides only)
        bu_g = self.vector_offset[self._nf + nU:self._nf + self._nb]
        bl_g = self.vector_offset[self._nf + self._nb + nU:self._nf + 2 * self._nb]
        self._up_idx = np.flatnonzero(bu_g < INF / 2)
        self._lo_idx = np.flatnonzero(bl_g > -INF / 2)
        IU = np.hstack([np.eye(nU), np.zeros((nU, nzt - nU))])
        Agt = np.hstack([self.Ag, np.zeros((self.Ag.shape[0], 1))])
        A_lin = np.vstack([IU, -IU, Agt[self._up_idx], -Agt[self._lo_idx]])
        # SOC: s = b - A z = [tau; R] with R = Rz z + Rp p + Rd delta + Ru u(k-1) (W Xi, tracking, move rows)
        nr = self.n_cost_rows
        A_soc = np.zeros((1 + nr, nzt))
        A_soc[0, nz] = -1.0
        A_soc[1:, :nz] = -self.Rz
        self._A_cl = sp.csc_matrix(np.vstack([A_lin, A_soc]))
        self._n_lin = A_lin.shape[0]
        P = np.zeros((nzt, nzt))
        P[nU:nz, nU:nz] = 2.0 * self.reg * np.eye(2 * m)
        self._P_cl = sp.csc_matrix(np.triu(P))
        self._cones = [clarabel.NonnegativeConeT(self._n_lin), clarabel.SecondOrderConeT(1 + nr)]
        st = clarabel.DefaultSettings()
        st.verbose = False
        st.presolve_enable = False
        for k, v in self.solver_options.items():
            setattr(st, k, v)
        self._cl_settings = st
        self.load_vectors(np.zeros(self.n), np.zeros(self.m))
        q, b = self._clarabel_vectors()
        self._cl = clarabel.DefaultSolver(self._P_cl, q, self._A_cl, b, self._cones, st)
        self._cl_update_ok = hasattr(self._cl, "update")

    def _clarabel_vectors(self):
        nU = self.nU
        bu = self._bu
        bl = self._bl
        b = np.concatenate([bu[:nU], -bl[:nU], bu[nU:][self._up_idx], -bl[nU:][self._lo_idx],
                            [0.0], self._sb])
        return self._f.copy(), b


    def _solve_daqp(self):
        d = self._daqp
        d.update(f=self._f, bupper=self._bu, blower=self._bl)
        z, fval, ef, info = d.solve()
        if ef > 0:
            return z, ef, True, "", fval
        return None, ef, False, _DAQP_FLAGS.get(ef, f"DAQP exitflag {ef}"), np.nan

    def _solve_qpsolvers(self):
        import qpsolvers
        nU = self.nU
        bu, bl = self._bu, self._bl
        h = np.concatenate([bu[nU:][self._up_idx], -bl[nU:][self._lo_idx]])
        lb = np.full(self.nz, -np.inf)
        ub = np.full(self.nz, np.inf)
        lb[:nU] = bl[:nU]
        ub[:nU] = bu[:nU]
        try:
            sol = qpsolvers.solve_problem(
                qpsolvers.Problem(self._Hq, self._f.copy(), self._G, h, None, None, lb, ub),
                solver=self.solver, initvals=self._z_prev, **self.solver_options)
        except Exception as exc:  # solver-specific failures
            return None, -1, False, f"{self.solver} raised {type(exc).__name__}: {exc}", np.nan
        if sol.found and sol.x is not None:
            return np.asarray(sol.x, float), 1, True, "", float(sol.obj) if sol.obj is not None else np.nan
        return None, 0, False, f"{self.solver}: no solution found", np.nan

    def _solve_clarabel(self):
        q, b = self._clarabel_vectors()
        if self._cl_update_ok:
            try:
                self._cl.update(q=q, b=b)
            except Exception:
                self._cl_update_ok = False
        if not self._cl_update_ok:
            self._cl = self._clarabel.DefaultSolver(self._P_cl, q, self._A_cl, b, self._cones, self._cl_settings)
        sol = self._cl.solve()
        st = sol.status
        name = str(st).split(".")[-1]
        if name in ("Solved", "AlmostSolved"):
            return np.asarray(sol.x, float)[:self.nz], (1 if name == "Solved" else 2), True, \
                ("" if name == "Solved" else "clarabel: almost solved"), float(sol.obj_val)
        return None, -1, False, f"clarabel: {name}", np.nan


    def _cold_start(self) -> None:
        if getattr(self, "_daqp", None) is not None:
            ef = self._daqp.update(sense=np.zeros(self._nb, dtype=np.intc))
            if ef is not None and ef < 0:
                raise RuntimeError(f"DAQP update (cold start) failed (exitflag {ef})")



def backend_defaults(solver: str) -> dict[str, Any]:
    """The options the PSSC gives the qpsolvers back-end ``solver`` (lower case) unless the user's override them:
    tolerances that make the iterative back-ends reliable on this QP (``{}`` for the others)."""
    if solver == "proxqp":
        return {"eps_abs": 1e-9}          # default 1e-5 fails on some inadmissible targets
    if solver == "osqp":
        try:
            import osqp
            polish = "polishing" if int(str(osqp.__version__).split(".")[0]) >= 1 else "polish"
        except Exception:  # pragma: no cover
            polish = "polish"
        return {"eps_abs": 1e-7, "eps_rel": 1e-7, "max_iter": 20000, polish: True}
    return {}


_DAQP_FLAGS = {
    -1: "DAQP: infeasible",
    -2: "DAQP: cycling detected",
    -3: "DAQP: unbounded",
    -4: "DAQP: iteration limit reached",
    -5: "DAQP: nonconvex problem",
    -6: "DAQP: initial working set overdetermined",
}
