"""A controller's design as generated C constants, for the native law (``fmu_controller/native/``).

What is computed once stays Python: the identified model, the sliding gains (Eq. 7, 11), the Kalman gain,
the terminal set (Eq. 17), the condensed QP of Eq. 20 (H, A and the affine maps of its vectors), the
admissible-output polygon, the plant's reachable outputs on the map (the published admissible reference,
controller.py) and the steady-state map with its lag weights.  :func:`write_design` takes
them from a built :class:`~fmu_controller.controller.CycleController` and writes

* ``<name>.h``: ``extern const RcciLawDesign <symbol>;``
* ``<name>.c``: ``static const`` arrays and the ``RcciLawDesign`` (``native/rcci_law.h``) pointing at them.

The online law of every cycle (``native/rcci_law.c``) reads only these constants.  The files depend on the
design alone, never on the time or the machine: the same controller gives the same bytes (doubles are
written with ``repr``, which round-trips exactly).

The native law covers the settings the C code implements and refuses the others by name
(:func:`check_native`): ``objective = "socp"`` (Clarabel), a ``solver`` other than DAQP, ``kf_mode =
"time_varying"`` and models with other than two inputs and two outputs.
"""
from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np

from .controller import ControllerSettings, CycleController
from .linear_model import LinearModel
from .steady_map import SteadyStateMap

__all__ = ["check_native", "design_source", "write_design", "DAQP_SETTINGS"]

#: DAQP settings the native law can override (``solver_options``), as daqp.Model's ``settings`` names them
DAQP_SETTINGS = ("primal_tol", "dual_tol", "zero_tol", "pivot_tol", "progress_tol", "cycle_tol", "iter_limit",
                 "fval_bound", "eps_prox", "eta_prox", "rho_soft", "w_soft", "rel_subopt", "abs_subopt",
                 "sing_tol", "refactor_tol", "time_limit", "eq_reduction", "presolve")


def check_native(settings: ControllerSettings, model: LinearModel) -> None:
    """ValueError naming the setting if the native law does not implement ``settings`` on ``model``."""
    s = settings
    if model.m != 2 or model.p != 2:
        raise ValueError(f"the native law needs a model with 2 inputs and 2 outputs, got {model.m} inputs and "
                         f"{model.p} outputs")
    if s.kf_mode != "steady":
        raise ValueError(f"the native law has the steady Kalman filter only, got kf_mode={s.kf_mode!r}")
    if s.law == "pssc":
        if s.objective != "qp":
            raise ValueError(f"the native PSSC solves the QP with DAQP; objective={s.objective!r} (Clarabel's "
                             "SOCP) is Python only")
        if s.solver != "daqp":
            raise ValueError(f"the native PSSC solves the QP with DAQP, got solver={s.solver!r}")
    unknown = sorted(set(s.solver_options) - set(DAQP_SETTINGS))
    if unknown:
        raise ValueError(f"solver_options {unknown} are not DAQP settings (known: {', '.join(DAQP_SETTINGS)})")
    for k, v in s.solver_options.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
            raise ValueError(f"solver_options[{k!r}] must be a finite number, got {v!r}")


def _num(v: float) -> str:
    v = float(v)
    if math.isnan(v):
        return "NAN"
    if math.isinf(v):
        return "INFINITY" if v > 0 else "-INFINITY"
    return repr(v)


def _flat(a) -> list:
    return [float(x) for x in np.asarray(a, float).ravel(order="C")]


def _law_fields(c: CycleController) -> dict:
    """Sizes, indices, boxes, the filter and the DSMC (every law)."""
    s, model, kf = c.settings, c.model, c.kf
    x0 = model.x0
    return {
        "law": 0 if c.pssc is not None else 1,
        "n": model.n, "m": model.m, "na": kf.na,
        "N": int(s.N), "Nl": c._Nl, "preview": int(s.preview), "preview_used": c._pv_used,
        "delay_cycles": int(s.delay_cycles), "offset_free": int(kf.offset_free),
        "iy_ca50": c._iy_ca50, "iy_imep": c._iy_imep, "iu_soi": c._iu_soi, "iu_fq": c._iu_fq,
        "ix_t": -1 if c._ix_t is None else c._ix_t, "ix_p": -1 if c._ix_p is None else c._ix_p,
        "x0_T_soc": math.nan if c._ix_t is None else float(x0[c._ix_t]),
        "x0_P_soc": math.nan if c._ix_p is None else float(x0[c._ix_p]),
        "u0": model.u0, "y0": model.y0, "u_lo": c._u_lo, "u_hi": c._u_hi,
        "u_min": c.u_min, "u_max": c.u_max,
        "meas_lims": c._meas_lims, "ref_lims": c._ref_lims,
        "kf_M": kf.M_steady, "kf_C": kf.C, "kf_AB": np.hstack([kf.A, kf.B]),
        "A": model.A, "B": model.B,
        "dsmc_Mall": c.dsmc.vector_map, "dsmc_Md": c.dsmc.preview_map,
    }


def _pssc_fields(c: CycleController) -> dict:
    """The condensed QP (Eq. 20), its per-cycle affine maps, the admissible-output polygon and the polygon of
    the plant's reachable outputs the published admissible reference stays in."""
    q = c.pssc
    if q is None:
        return {"nz": 0, "nU": 0, "nf": 0, "nb": 0, "mg": 0, "nv": 0, "uses_last_input": 0,
                "n_Y_rows": 0, "n_Y_vertices": 0, "n_R_vertices": 0}
    if q._Y_rows is None:
        q._admissible_polygon()
    F, f = q._Y_rows
    V = q._Y_vertices
    out = {"nz": q.nz, "nU": q.nU, "nf": q._nf, "nb": q._nb, "mg": q.Ag.shape[0], "nv": q.vector_map.shape[0],
           "uses_last_input": int(q.uses_last_input),
           "H": q.H, "Ag": q.Ag, "Mall": q.vector_map, "call": q.vector_offset, "Md": q.preview_map,
           "offset_weight": q.offset_weight,
           "n_Y_rows": F.shape[0], "Y_F": F, "Y_f": f, "n_Y_vertices": 0 if V is None else V.shape[0]}
    if q.uses_last_input:
        out["Mu"] = q.last_input_map
    if V is not None:
        W, invW = q._Y_polygon.edges
        out.update({"Y_V": V, "Y_W": W, "Y_invW": invW})
    R = c._reach
    out["n_R_vertices"] = 0 if R is None else R.vertices.shape[0]
    if R is not None:
        out.update({"R_V": R.vertices, "R_W": R.edges[0], "R_invW": R.edges[1], "R_weight": c._reach_w})
    return out


def _map_fields(c: CycleController) -> dict:
    """The steady-state map (PSSC+ ``steady_map``): grids, bilinear cell coefficients, lag weights."""
    ssm: SteadyStateMap | None = c._ssm
    if ssm is None:
        return {"steady_map": 0, "map_n0": 0, "map_n1": 0}
    g0, g1 = ssm.grids
    return {"steady_map": 1, "map_n0": len(g0), "map_n1": len(g1), "map_grid0": g0, "map_grid1": g1,
            "map_inv_width0": ssm._inv_width[0], "map_inv_width1": ssm._inv_width[1],
            "map_cells": ssm._C, "map_lag": ssm.lag}


def design_fields(controller: CycleController) -> dict:
    """Every constant of the native law's design (``RcciLawDesign``'s fields): ints, floats and arrays."""
    check_native(controller.settings, controller.model)
    return {**_law_fields(controller), **_pssc_fields(controller), **_map_fields(controller)}


def _settings_text(controller: CycleController) -> str:
    s = controller.settings
    d = {f: getattr(s, f) for f in s.__dataclass_fields__}
    return json.dumps(d, sort_keys=True, default=list)


def model_digest(controller: CycleController) -> str:
    """SHA-256 of the design model's JSON (sorted keys): which model a generated design came from."""
    text = json.dumps(controller.model.to_dict(), sort_keys=True, default=lambda a: np.asarray(a).tolist())
    return hashlib.sha256(text.encode()).hexdigest()


def design_source(controller: CycleController, symbol: str = "rcci_law_design", header: str = "design.h"
                  ) -> tuple[str, str]:
    """(header text, C source text) of ``controller``'s design as the constant ``symbol``."""
    if not symbol.isidentifier():
        raise ValueError(f"symbol must be a C identifier, got {symbol!r}")
    fields_ = design_fields(controller)
    settings = _settings_text(controller)
    opts = sorted(controller.settings.solver_options.items())
    arrays, members = [], []
    for name, value in fields_.items():
        if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
            members.append(f"    .{name} = {int(value)},")
        elif isinstance(value, float):
            members.append(f"    .{name} = {_num(value)},")
        else:
            vals = _flat(value)
            if not vals:
                continue
            body = ",\n".join("    " + ", ".join(_num(v) for v in vals[i:i + 4]) for i in range(0, len(vals), 4))
            arrays.append(f"static const double {symbol}_{name}[{len(vals)}] = {{\n{body}\n}};\n")
            members.append(f"    .{name} = {symbol}_{name},")
    if opts:
        body = ",\n".join(f'    {{"{k}", {_num(v)}}}' for k, v in opts)
        arrays.append(f"static const RcciSolverOption {symbol}_solver_options[{len(opts)}] = {{\n{body}\n}};\n")
        members.append(f"    .solver_options = {symbol}_solver_options,")
    members.append(f"    .n_solver_options = {len(opts)},")
    guard = "RCCI_" + "".join(ch if ch.isalnum() else "_" for ch in header).upper()
    comment = ("/* Generated by fmu_controller/native_design.py from a CycleController; do not edit.\n"
               f" * Settings: {settings.replace('*/', '* /')}\n * Model (SHA-256 of its JSON): {model_digest(controller)}\n */\n")
    h = (f"{comment}#ifndef {guard}\n#define {guard}\n\n#include \"rcci_law.h\"\n\n"
         f"extern const RcciLawDesign {symbol};\n\n#endif\n")
    c = (f"{comment}#include <math.h>\n#include \"{header}\"\n\n" + "\n".join(arrays) +
         f"\nconst RcciLawDesign {symbol} = {{\n" + "\n".join(members) + "\n};\n")
    return h, c


def write_design(controller: CycleController, out_dir, name: str = "design", symbol: str = "rcci_law_design"
                 ) -> tuple[Path, Path]:
    """Write ``<name>.h`` and ``<name>.c`` (the design of ``controller``) into ``out_dir``; returns their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    h, c = design_source(controller, symbol, f"{name}.h")
    ph, pc = out / f"{name}.h", out / f"{name}.c"
    ph.write_text(h)
    pc.write_text(c)
    return ph, pc
