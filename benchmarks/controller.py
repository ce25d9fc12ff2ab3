"""Cost of one PSSC cycle: Python object, FMU, bare DAQP, cvxpy; on the identified model.

    python benchmarks/controller.py [--cycles 3000] [--repeats 5] [--preview 5] [--fmu models/fmu/PSSC.fmu]
    python benchmarks/controller.py --smoke     # every path on a few cycles (a check, no figures)

Everything is measured in this one run, on this machine, with the default controller settings
(PSSC of Eq. 20, N = 5, QP objective, persistent daqp.Model) and ``preview`` = --preview (default 5,
what our master sets: the targets of the next cycles are given every step) and the linear design model
fmu_controller/data/rcci_linear.json (== models/rcci_linear.json) unless --model is given.

Sequence: one closed loop on the linear model with process and measurement noise and a target
that changes every 50 cycles between admissible and inadmissible set points, so constraints
become active and the active set changes between cycles. Its measurements and targets are then
REPLAYED to every path below (the controller is deterministic, so the Python object and the FMU
see the same states and solve the same QPs; the per-cycle QP vectors f, bupper, blower and the
PSSC solution are recorded in the closed loop). Reported: medians per cycle [us]; the paths
compared in a ratio are timed interleaved, so a change of machine load hits both alike.

* CycleController.step (filter + QP vectors + QP), timed around the call, and its solve_time;
* the PSSC FMU through fmpy: set 4 inputs, one doStep of one cycle, get 6 outputs; and the
  FMU-reported solve_time output;
* bare DAQP on the same QPs: ``daqp.solve(H, f, A, bupper, blower, sense)`` (cold: new workspace
  each call) and a persistent ``daqp.Model`` with ``update`` + ``solve`` (warm working set: what
  the PSSC uses);
* the same problem written in cvxpy (states as variables, Parameters x and y_d, DPP), solved
  with each requested QP solver (the PSSC's tolerances for OSQP) on the first --cvxpy-cycles
  cycles; its plan and objective are checked against the PSSC's; the PSSC step is timed again
  right before and after, for the ratio. cvxpy is optional (``pip install cvxpy``, extra [bench]);
* for reference: the SOCP variant (exact ||Xi||_2, Clarabel), qpsolvers backends, the DSMC and the
  PSSC+ preset (psscplus_fmu.PSSC_PLUS with --preview).

Targets: PSSC step / bare cold daqp.solve < 1.5; cvxpy / PSSC step >= 10; PSSC+ step / PSSC step <= 2.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

import fmu_controller
from fmu_controller.controller import ControllerSettings, CycleController
from fmu_controller.linear_model import LinearModel
from fmu_controller.pssc_solvers import backend_defaults
from fmu_controller.psscplus_fmu import PSSC_PLUS

#: target offsets from the operating point (CA50 [CAD], IMEP [kPa]); some outside the reachable set
OFFSETS = ((2.0, 90.0), (-1.0, 220.0), (4.0, -160.0), (0.0, 0.0), (9.0, 40.0), (1.0, 140.0), (-6.0, -80.0))
MODEL_FILE = Path(fmu_controller.__file__).parent / "data" / "rcci_linear.json"   # bundled in the FMU
FMU_OUT = ["SOI", "FQ", "CA50_adm", "IMEP_adm", "status", "solve_time"]


def target(model, k):
    """Target of step k (absolute CA50, IMEP)."""
    return model.y0 + OFFSETS[(k // 50) % len(OFFSETS)]


def closed_loop(ctrl, model, cycles, seed=0):
    """Closed loop on the linear model; returns the replayable inputs and the per-cycle QP data."""
    rng = np.random.default_rng(seed)
    x = np.zeros(model.n)
    y0 = model.y0
    meas, qps, z, p, u_out = [], [], [], [], []
    for k in range(cycles):
        ref = target(model, k)
        fut = [target(model, k + j) for j in range(1, 11)]
        y = model.C @ x + y0 + rng.normal(size=model.p) * [0.5, 5.0]
        meas.append((float(y[0]), float(y[1]), float(ref[0]), float(ref[1]), [float(f[0]) for f in fut],
                     [float(f[1]) for f in fut]))
        o = ctrl.step(*meas[-1])
        if o.status != 0:
            raise RuntimeError(f"cycle {k}: status {o.status}: {o.message}")
        qps.append(tuple(v.copy() for v in ctrl.pssc.qp_vectors))          # what DAQP was given
        z.append(ctrl.pssc.last_solution.copy())
        p.append((ctrl.kf.x_post[:model.n].copy(), ref - y0))                 # PSSC parameters x, y_d (preview 0)
        u_out.append((o.SOI, o.FQ))
        x = model.A @ x + model.B @ (np.array([o.SOI, o.FQ]) - model.u0) + rng.normal(size=model.n) * [
            0.2, 2.0, 8.0, 2.0]
    return meas, qps, np.array(z), p, np.array(u_out)


def replay(ctrl, meas):
    """Seconds per CycleController.step (timed around the call), reported solve_time, commands, non-OK count."""
    ctrl.reset()
    dt, st, u, bad = [], [], [], 0
    for m in meas:
        t0 = time.perf_counter()
        o = ctrl.step(*m)
        dt.append(time.perf_counter() - t0)
        st.append(o.solve_time)
        u.append((o.SOI, o.FQ))
        bad += o.status != 0
    return np.array(dt), np.array(st), np.array(u), bad


def active_sets(P, z, qps, tol=1e-7):
    """Active constraints per cycle (simple bounds on U + general rows) from the recorded solutions."""
    out = []
    for zk, (_, bu, bl) in zip(z, qps):
        r = np.concatenate([zk[:P.nU], P.Ag @ zk])
        out.append(tuple(np.flatnonzero((np.abs(r - bu) <= tol * (1 + np.abs(bu))) |
                                        (np.abs(r - bl) <= tol * (1 + np.abs(bl))))))
    return out


def cvxpy_problem(P):
    """Eq. 20 (QP objective) as a cvxpy user writes it: predicted states as variables, DPP Parameters."""
    import cvxpy as cp
    d, N, n, m = P.design, P.N, P.n, P.m
    x, yd = cp.Parameter(n, name="x"), cp.Parameter(m, name="y_d")
    X, U = cp.Variable((n, N + 1)), cp.Variable((m, N))
    yt, t = cp.Variable(m), cp.Variable(m)
    ylo, yhi = np.isfinite(P.y_lo), np.isfinite(P.y_hi)
    cons = [X[:, 0] == x, X[:, 1:] == d.A @ X[:, :N] + d.B @ U,
            U >= P.u_lo[:, None] @ np.ones((1, N)), U <= P.u_hi[:, None] @ np.ones((1, N)),
            P.T.F[:, :n] @ X[:, N] + P.T.F[:, n:] @ yt <= P.T.f, yt - yd <= t, yd - yt <= t]
    if N > 1:
        Y = d.G @ X[:, 1:N]
        cons += [Y[ylo] >= P.y_lo[ylo][:, None] @ np.ones((1, N - 1))] if ylo.any() else []
        cons += [Y[yhi] <= P.y_hi[yhi][:, None] @ np.ones((1, N - 1))] if yhi.any() else []
    Xi = d.GA_bG @ X[:, :N] + d.GB @ U - cp.reshape((np.eye(m) + d.beta) @ yt, (m, 1), order="F") @ np.ones((1, N))
    obj = cp.sum_squares(np.diag(P.xi_weight) @ Xi) + P.offset_weight @ t + \
        P.reg * (cp.sum_squares(yt - yd) + cp.sum_squares(t))
    prob = cp.Problem(cp.Minimize(obj), cons)
    assert prob.is_dpp()
    return prob, x, yd, U, yt, t


def us(v):
    return np.median(v) * 1e6


def timed_passes(args, ctrl, meas, qps, z, u_cl):
    """Python object, FMU, bare DAQP over the same sequence: (rows, PSSC step, FMU step, bare cold, bare warm)."""
    import daqp

    P = ctrl.pssc
    # 1-3. Python object, FMU, bare DAQP: passes over the same sequence, interleaved so that load
    # changes on the machine hit every path alike; pass 0 is the warm-up and checks the results.
    from cosim.tools.build import build
    from cosim.fmi.fmu_io import FMUInstance
    tmp = tempfile.TemporaryDirectory()
    fmu_path = Path(args.fmu) if args.fmu else build(["PSSC"], Path(tmp.name))[0]
    h = 120.0 / 1000.0   # one cycle at the FMU's default N_e = 1000 rpm
    H, A = P.H, P.Ag
    sense = np.zeros(P.nU + P.n_rows, dtype=np.intc)

    # ONE FMU instance for all passes (a second pythonfmu instance in this process crashes fmpy), so
    # passes > 0 start from the end state of the previous one instead of a reset: only the first
    # cycles of those passes see slightly different QPs.  Pass 0 starts fresh and checks the commands.
    fmu = FMUInstance(fmu_path, logging_on=False)
    fmu.initialize(parameters={"N": args.N, "preview": args.preview})
    clock = [0]
    pv_names = [f"CA50_ref_preview[{j}]" for j in range(1, 11)] + [f"IMEP_ref_preview[{j}]" for j in range(1, 11)]

    def fmu_pass():
        dt, st, u = [], [], []
        for ca, im, car, imr, pca, pim in meas:
            t0 = time.perf_counter()
            fmu.set({"CA50": ca, "IMEP": im, "CA50_ref": car, "IMEP_ref": imr, **dict(zip(pv_names, pca + pim))})
            fmu.do_step(clock[0] * h, h)
            o = fmu.get(FMU_OUT)
            dt.append(time.perf_counter() - t0)
            clock[0] += 1
            st.append(o["solve_time"])
            u.append((o["SOI"], o["FQ"]))
            if o["status"] != 0:
                raise RuntimeError(f"FMU cycle {clock[0]}: status {o['status']}")
        return dt, st, np.array(u)

    def cold_pass():
        dt, zs = [], []
        for f, bu, bl in qps:
            t0 = time.perf_counter()
            zs.append(daqp.solve(H, f, A, bu, bl, sense)[0])
            dt.append(time.perf_counter() - t0)
        return dt, np.array(zs)

    def warm_pass():
        mdl = daqp.Model()
        mdl.setup(H, qps[0][0].copy(), A, qps[0][1].copy(), qps[0][2].copy(), sense.copy())
        dt, zs = [], []
        for f, bu, bl in qps:
            t0 = time.perf_counter()
            mdl.update(f=f, bupper=bu, blower=bl)
            zs.append(mdl.solve()[0])
            dt.append(time.perf_counter() - t0)
        return dt, np.array(zs)

    t = {k: [] for k in ("py", "py_solve", "fmu", "fmu_solve", "cold", "warm")}
    for r in range(args.repeats + 1):
        py, fm, cold, warm = replay(ctrl, meas), fmu_pass(), cold_pass(), warm_pass()
        if r == 0:
            du_py, du_fmu = np.max(np.abs(py[2] - u_cl)), np.max(np.abs(fm[2] - u_cl))
            dz_cold, dz_warm = np.max(np.abs(cold[1] - z)), np.max(np.abs(warm[1] - z))
            continue
        for key, v in zip(t, (py[0], py[1], fm[0], fm[1], cold[0], warm[0])):
            t[key].extend(v)
    fmu.close()
    tmp.cleanup()
    py_step, fmu_step, bare_cold, bare_warm = us(t["py"]), us(t["fmu"]), us(t["cold"]), us(t["warm"])
    rows = [("CycleController.step (filter + QP), Python", py_step, f"replay vs closed loop: max |du| {du_py:.1e}"),
             ("  its solve_time (QP vectors + update + solve)", us(t["py_solve"]), ""),
             ("PSSC FMU: set + doStep(1 cycle) + get, fmpy", fmu_step, f"vs Python: max |du| {du_fmu:.1e}"),
             ("  FMU-reported solve_time output", us(t["fmu_solve"]), ""),
             ("bare daqp.solve(H, f, A, bu, bl), cold", bare_cold, f"vs PSSC: max |dz| {dz_cold:.1e}"),
             ("bare daqp.Model update + solve, warm (as PSSC)", bare_warm, f"vs PSSC: max |dz| {dz_warm:.1e}")]

    return rows, py_step, fmu_step, bare_cold, bare_warm


def cvxpy_rows(args, P, ctrl, meas, par, z, qps):
    """Rows and {solver: (cvxpy us, PSSC us)} of Eq. 20 written in cvxpy (none without cvxpy or with preview)."""
    H = P.H
    rows, cvx = [], {}
    try:
        import cvxpy as cp
    except ImportError:
        cp = None
        print("cvxpy is not installed (pip install cvxpy, or the [bench] extra): cvxpy rows skipped")
    if cp is not None and args.preview:
        print("--preview > 0: cvxpy rows skipped (they formulate Eq. 20 without preview)")
    elif cp is not None:
        prob, xp, ydp, U, yt, tv = cvxpy_problem(P)
        nU = P.nU
        for solver in [s.strip().upper() for s in args.cvxpy_solvers.split(",") if s.strip()]:
            if solver not in cp.installed_solvers():
                print(f"cvxpy solver {solver} not installed: skipped")
                continue
            opts = backend_defaults(solver.lower())   # the PSSC's tolerances for the iterative backends
            nc = min(args.cvxpy_cycles, len(par))
            # the PSSC step again, right before and after (not cycle by cycle: cvxpy would evict its caches)
            dt_py = list(replay(ctrl, meas[:nc])[0])
            dt, du, dj, fails = [], 0.0, [], 0
            for k, (x, yd) in enumerate(par[:nc]):
                xp.value, ydp.value = x, yd
                t0 = time.perf_counter()
                try:
                    prob.solve(solver=solver, **opts)
                except cp.SolverError:
                    pass
                dt.append(time.perf_counter() - t0)
                if prob.status not in ("optimal", "optimal_inaccurate") or U.value is None:
                    fails += 1
                    continue
                zc = np.concatenate([U.value.T.ravel(), yt.value, tv.value])
                du = max(du, np.max(np.abs(zc[:nU] - z[k, :nU])))
                f = qps[k][0]   # relative gap of the condensed QP objective, cvxpy's solution vs the PSSC's
                jp = z[k] @ (0.5 * H @ z[k] + f)
                dj.append((zc @ (0.5 * H @ zc + f) - jp) / max(1.0, abs(jp)))
            dt_py += list(replay(ctrl, meas[:nc])[0])
            ok = fails == 0 and du <= args.tol and max(map(abs, dj), default=0) <= args.obj_tol
            cvx[solver] = (us(dt[1:]), us(dt_py))     # first solve compiles the DPP problem
            label = f"cvxpy (DPP) + {solver}" + (" (eps 1e-7)" if opts else "")
            rows.append((f"{label}, prob.solve()", cvx[solver][0],
                         f"vs PSSC: max |dU| {du:.0e}, rel. objective gap "
                         f"{min(dj, default=np.nan):.0e}..{max(dj, default=np.nan):.0e}"
                         + (f", {fails} failed" if fails else "") + (" ok" if ok else " > tol")))

    return rows, cvx


def reference_rows(args, model, meas):
    """Rows of the reference controllers (replayed measurements; their own closed-loop estimates), the
    PSSC with default settings on the same cycles last but one and the PSSC+ last (their ratio)."""
    rows = []
    import qpsolvers
    ref = meas[:args.ref_cycles]
    refs = [("PSSC SOCP/clarabel step (exact ||Xi||_2)", dict(objective="socp", solver="clarabel"))] + \
        [(f"PSSC QP/{b} step (qpsolvers)", dict(solver=b)) for b in ("proxqp", "osqp", "clarabel")
         if b in qpsolvers.available_solvers] + [("DSMC step (filter + Eq. 7)", dict(law="dsmc")),
                                                 ("PSSC step (default settings), same cycles", {}),
                                                 ("PSSC+ step (PSSC_PLUS preset)",
                                                  {k: v for k, v in PSSC_PLUS.items() if k != "preview"})]
    for label, s in refs[-3:] if args.smoke else refs:  # smoke: each controller built costs its terminal set
        c = CycleController(model, ControllerSettings(N=args.N, preview=args.preview, **s))
        replay(c, ref[:50])
        res = replay(c, ref)
        note = f", status != 0 in {res[3]} (saturated or fallback)" if res[3] else ""
        rows.append((label, us(res[0]), f"{len(ref)} cycles{note}"))

    return rows


def report(rows, cvx, py_step, fmu_step, bare_cold, bare_warm) -> None:
    """The table of medians and the ratios against their targets."""
    print(f"\nmedians per cycle, {sys.platform}")
    print(f"{'path':50s} {'us':>9s}  note")
    for label, v, note in rows:
        print(f"{label:50s} {v:9.1f}  {note}")
    print("\nratios (medians)")
    r = py_step / bare_cold
    print(f"  {'PSSC step / bare cold daqp.solve':38s} {r:7.2f}   target < 1.5: {'met' if r < 1.5 else 'MISSED'}")
    print(f"  {'PSSC step / bare warm daqp.Model':38s} {py_step / bare_warm:7.2f}   "
          "(the filter, QP vectors and call overhead on top)")
    for solver, (v, p) in cvx.items():
        r = v / p
        print(f"  {'cvxpy+' + solver + ' / PSSC step':38s} {r:7.0f}   target >= 10: "
              f"{'met' if r >= 10 else 'MISSED'} (PSSC step timed before/after it: {p:.1f} us)")
    print(f"  {'FMU step / Python step':38s} {fmu_step / py_step:7.1f}")
    same = {label.split(" step")[0]: v for label, v, _ in rows if label.endswith(("same cycles", "preset)"))}
    r = same["PSSC+"] / same["PSSC"]
    print(f"  {'PSSC+ step / PSSC step':38s} {r:7.2f}   target <= 2: {'met' if r <= 2 else 'MISSED'}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cycles", type=int, default=3000)
    ap.add_argument("--N", type=int, default=5, help="horizon (also set in the FMU)")
    ap.add_argument("--preview", type=int, default=5, help="preview targets used (also set in the FMU; the cvxpy "
                    "rows compare against Eq. 20 without preview, so they need --preview 0)")
    ap.add_argument("--repeats", type=int, default=5, help="replays of the sequence for the fast paths")
    ap.add_argument("--model", default=str(MODEL_FILE), help="LinearModel JSON (the one bundled in the FMU)")
    ap.add_argument("--fmu", help="PSSC FMU (default: build ours into a temp folder)")
    ap.add_argument("--cvxpy-solvers", default="CLARABEL,OSQP,DAQP", help="cvxpy solvers to try, comma-separated")
    ap.add_argument("--cvxpy-cycles", type=int, default=1000, help="first cycles of the sequence solved by cvxpy")
    ap.add_argument("--tol", type=float, default=1e-3,
                    help="max |U_cvxpy - U_PSSC| accepted [CAD, mg] (the cost is flat along some plans: ~1e-8 "
                         "objective change for 1e-4 in U)")
    ap.add_argument("--obj-tol", type=float, default=1e-7, help="max relative objective gap accepted")
    ap.add_argument("--ref-cycles", type=int, default=600, help="cycles of the slow reference rows")
    ap.add_argument("--smoke", action="store_true", help="120 cycles, 1 repeat, 60 reference and cvxpy cycles, "
                                                         "the DSMC, PSSC and PSSC+ reference rows only: a check that this "
                                                         "script works, no figures")
    args = ap.parse_args(argv)
    if args.smoke:
        args.cycles, args.repeats, args.ref_cycles, args.cvxpy_cycles = 120, 1, 60, 60
    warnings.simplefilter("ignore")
    model = LinearModel.from_json(args.model)
    ctrl = CycleController(model, ControllerSettings(N=args.N, preview=args.preview))
    P, T = ctrl.pssc, ctrl.T
    assert ctrl.fused and P.solver == "daqp", "default settings are expected to use the fused DAQP path"
    meas, qps, z, par, u_cl = closed_loop(ctrl, model, args.cycles)
    act = active_sets(P, z, qps)
    n_change = sum(a != b for a, b in zip(act, act[1:]))
    n_bind = sum(any(i < P.nU + P.n_rows - 2 * P.m for i in a) for a in act)   # not counting the L1 slack rows
    if Path(args.model).resolve() != MODEL_FILE.resolve() and not args.fmu:
        print(f"note: the FMU bundles {MODEL_FILE.name}, not {args.model}: its commands will differ")
    print(f"model {Path(args.model).name}, N = {args.N}, preview = {args.preview}; terminal set {T.n_rows} rows ({T.iterations} Gilbert-Tan "
          f"iterations, {T.compute_time * 1e3:.0f} ms); QP {P.nz} variables, {P.nU} bounds + {P.n_rows} rows")
    print(f"sequence: {args.cycles} closed-loop cycles, target changes every 50; input/output/terminal "
          f"constraints active in {n_bind} cycles; {len(set(act))} distinct active sets (incl. L1 slack rows), "
          f"changing in {n_change} cycles")

    rows, py_step, fmu_step, bare_cold, bare_warm = timed_passes(args, ctrl, meas, qps, z, u_cl)
    cvx_rows, cvx = cvxpy_rows(args, P, ctrl, meas, par, z, qps)
    rows += cvx_rows + reference_rows(args, model, meas)
    report(rows, cvx, py_step, fmu_step, bare_cold, bare_warm)
    return 0


if __name__ == "__main__":
    sys.exit(main())
