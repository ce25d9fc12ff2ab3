"""Linear design model of the RCCI engine (cycle-to-cycle), in deviation variables.

The controller's design model is

    x(k+1) = A x(k) + B u(k),      y(k) = C x(k)

where ``x = X - x0``, ``u = U - u0`` and ``y = Y - C x0`` are DEVIATIONS of the
absolute state ``X = [CA50, T_soc, P_soc, IMEP]`` (CAD aTDC, K, kPa, kPa), input
``U = [SOI, FQ]`` (CAD bTDC, mg/cycle) and output ``Y = [CA50, IMEP]`` from the
operating point ``(x0, u0)`` (assumed to be an equilibrium of the plant).

JSON schema (``LinearModel.from_json`` / ``to_json``)::

    {
      "states":  ["CA50", "T_soc", "P_soc", "IMEP"],
      "inputs":  ["SOI", "FQ"],
      "outputs": ["CA50", "IMEP"],
      "units":   {"CA50": "CAD aTDC", "T_soc": "K", ...},
      "A": [[...], ...],  "B": [[...], ...],  "C": [[...], ...],
      "x0": [...],  "u0": [...],
      ... any other key (e.g. "source", "identified_on", "fit") -> LinearModel.meta
    }

``synthetic_rcci_model()`` returns a realistic synthetic model used for
development and tests until the identified model exists.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["LinearModel", "synthetic_rcci_model", "transmission_zeros"]

_CORE_KEYS = ("states", "inputs", "outputs", "units", "A", "B", "C", "x0", "u0")


def read_model_file(path) -> dict:
    """The JSON object of a linear-model file (``rcci-cosim linearize`` writes them): OSError if ``path`` is
    not a file, ValueError naming it if it is not valid JSON."""
    path = Path(path)
    if not path.is_file():
        raise OSError(f"{path}: no such file")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON: {exc}") from None


def _as_matrix(name: str, value: Any, shape: tuple[int, int] | None = None) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"LinearModel: {name} is not a numeric matrix: {exc}") from None
    if arr.ndim != 2:
        raise ValueError(f"LinearModel: {name} must be 2-D, got shape {arr.shape}")
    if shape is not None and arr.shape != shape:
        raise ValueError(f"LinearModel: {name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"LinearModel: {name} contains NaN or inf")
    return arr


def square_matrix(name: str, value: Any, size: int) -> np.ndarray:
    """(size, size) float matrix from a matrix or a length-``size`` diagonal;
    ValueError naming ``name`` if the shape is wrong or an entry is not finite."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} is not a numeric matrix: {value!r} ({exc})") from None
    if arr.ndim == 1:
        arr = np.diag(arr)
    if arr.shape != (size, size):
        raise ValueError(f"{name} must be {size}x{size} (or a length-{size} diagonal), got shape {arr.shape}: {value!r}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def _as_vector(name: str, value: Any, size: int) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"LinearModel: {name} is not a numeric vector: {exc}") from None
    if arr.size != size:
        raise ValueError(f"LinearModel: {name} must have {size} elements, got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"LinearModel: {name} contains NaN or inf")
    return arr


class StateSpaceSizes:
    """The sizes of a model with matrices ``A`` (n x n) and ``B`` (n x m): :class:`LinearModel` and
    :class:`~fmu_controller.sliding.SlidingDesign`."""

    @property
    def n(self) -> int:
        """Number of states, the rows of ``A``."""
        return self.A.shape[0]

    @property
    def m(self) -> int:
        """Number of inputs, the columns of ``B``."""
        return self.B.shape[1]


@dataclass
class LinearModel(StateSpaceSizes):
    """Discrete-time LTI model ``x+ = A x + B u, y = C x`` in deviation variables.

    Attributes
    ----------
    A, B, C : (n, n), (n, m), (p, n) arrays.
    x0, u0 : operating point (absolute units) the deviations refer to.
    states, inputs, outputs : names (default ``x1..``, ``u1..``, ``y1..``).
    units : ``{name: unit}`` (free-form strings).
    meta : every other key of the JSON file (kept verbatim on write).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    x0: np.ndarray
    u0: np.ndarray
    states: list[str] = field(default_factory=list)
    inputs: list[str] = field(default_factory=list)
    outputs: list[str] = field(default_factory=list)
    units: dict[str, str] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.A = _as_matrix("A", self.A)
        n = self.A.shape[0]
        if self.A.shape != (n, n):
            raise ValueError(f"LinearModel: A must be square, got shape {self.A.shape}")
        self.B = _as_matrix("B", self.B)
        if self.B.shape[0] != n:
            raise ValueError(f"LinearModel: B must have {n} rows (like A), got shape {self.B.shape}")
        m = self.B.shape[1]
        self.C = _as_matrix("C", self.C)
        if self.C.shape[1] != n:
            raise ValueError(f"LinearModel: C must have {n} columns (like A), got shape {self.C.shape}")
        p = self.C.shape[0]
        self.x0 = _as_vector("x0", self.x0, n)
        self.u0 = _as_vector("u0", self.u0, m)
        self.states = list(self.states) if self.states else [f"x{i + 1}" for i in range(n)]
        self.inputs = list(self.inputs) if self.inputs else [f"u{i + 1}" for i in range(m)]
        self.outputs = list(self.outputs) if self.outputs else [f"y{i + 1}" for i in range(p)]
        for label, names, size in (("states", self.states, n), ("inputs", self.inputs, m),
                                   ("outputs", self.outputs, p)):
            if len(names) != size:
                raise ValueError(f"LinearModel: {label} must list {size} names, got {len(names)}: {names}")
            if not all(isinstance(s, str) for s in names):
                raise ValueError(f"LinearModel: {label} must be strings, got {names}")
        self.units = {str(k): str(v) for k, v in dict(self.units or {}).items()}
        self.meta = dict(self.meta or {})

    # ------------------------------------------------------------------ sizes
    @property
    def p(self) -> int:
        return self.C.shape[0]

    @property
    def y0(self) -> np.ndarray:
        """Output at the operating point, ``C x0`` (absolute units)."""
        return self.C @ self.x0

    def index(self, kind: str, name: str) -> int:
        names = {"state": self.states, "input": self.inputs, "output": self.outputs}[kind]
        try:
            return names.index(name)
        except ValueError:
            raise KeyError(f"LinearModel has no {kind} named {name!r} (has {names})") from None

    def design_bounds(self) -> dict[str, float]:
        """Controller bound settings from the model's ``design`` key (written by ``rcci-cosim linearize``):
        ``{"SOI_min": .., "SOI_max": .., "FQ_min": .., ..., "IMEP_max": ..}`` for the boxes it gives, else {}."""
        design = self.meta.get("design") or {}
        out: dict[str, float] = {}
        for name, key in (("SOI", "input_box"), ("FQ", "input_box"), ("CA50", "output_box"), ("IMEP", "output_box")):
            box = (design.get(key) or {}).get(name)
            if box is not None:
                lo, hi = (float(v) for v in box)
                if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
                    raise ValueError(f"LinearModel: design.{key}.{name} = {box!r}: must be [low, high], low < high")
                out[f"{name}_min"], out[f"{name}_max"] = lo, hi
        return out

    def dc_gain(self) -> np.ndarray:
        """Steady-state gain dy/du = C (I - A)^-1 B (raises if A has an eigenvalue at 1)."""
        return self.C @ np.linalg.solve(np.eye(self.n) - self.A, self.B)

    # ------------------------------------------------------------------- JSON
    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "states": list(self.states),
            "inputs": list(self.inputs),
            "outputs": list(self.outputs),
            "units": dict(self.units),
            "A": self.A.tolist(),
            "B": self.B.tolist(),
            "C": self.C.tolist(),
            "x0": self.x0.tolist(),
            "u0": self.u0.tolist(),
        }
        for k, v in self.meta.items():
            if k not in d:
                d[k] = v
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "LinearModel":
        if not isinstance(d, dict):
            raise ValueError(f"LinearModel: expected a JSON object, got {type(d).__name__}")
        missing = [k for k in ("A", "B", "C", "x0", "u0") if k not in d]
        if missing:
            raise ValueError(f"LinearModel: missing key(s) {missing}")
        meta = {k: v for k, v in d.items() if k not in _CORE_KEYS}
        return cls(A=d["A"], B=d["B"], C=d["C"], x0=d["x0"], u0=d["u0"],
                   states=d.get("states") or [], inputs=d.get("inputs") or [],
                   outputs=d.get("outputs") or [], units=d.get("units") or {}, meta=meta)

    @classmethod
    def from_json(cls, path: str | Path) -> "LinearModel":
        path = Path(path)
        try:
            with path.open("r", encoding="utf-8") as fh:
                d = json.load(fh)
        except json.JSONDecodeError as exc:
            raise ValueError(f"LinearModel: {path} is not valid JSON: {exc}") from None
        try:
            return cls.from_dict(d)
        except ValueError as exc:
            raise ValueError(f"{exc} (in {path})") from None

    def to_json(self, path: str | Path) -> None:
        path = Path(path)
        with path.open("w", encoding="utf-8") as fh:
            json.dump(self.to_dict(), fh, indent=2)
            fh.write("\n")


def transmission_zeros(A, B, C) -> np.ndarray | None:
    """The n - m transmission zeros of a square model of relative degree one (``C B`` invertible), None
    otherwise: the eigenvalues of its zero dynamics ``N' (I - B (CB)^-1 C) A N`` on ``ker C`` (``N`` an
    orthonormal basis), the eigenvalues of ``A + B K`` the sliding law leaves besides ``-beta``
    (sliding.py). The model is minimum phase when all lie inside the unit circle."""
    A, B, C = (np.asarray(M, float) for M in (A, B, C))
    n, m = B.shape
    CB = C @ B
    if C.shape[0] != m or np.linalg.matrix_rank(CB) < m:
        return None
    _, _, vt = np.linalg.svd(C)
    N = vt[m:].T  # ker C
    P = np.eye(n) - B @ np.linalg.solve(CB, C)
    return np.linalg.eigvals(N.T @ P @ A @ N) if n > m else np.zeros(0)


def synthetic_rcci_model() -> LinearModel:
    """A synthetic but realistic RCCI cycle-to-cycle model (development stand-in).

    * A: eigenvalues ~0.16-0.48 (fast, stable residual-gas coupling): a hotter
      residual (T_soc) advances CA50, a later CA50 / higher IMEP heats the
      residual of the next cycle.
    * B (one-cycle sensitivities): dCA50/dSOI = +0.15 CAD/CAD,
      dCA50/dFQ = -0.3 CAD/mg, dIMEP/dSOI = -1.5 kPa/CAD, dIMEP/dFQ = +33 kPa/mg;
      T_soc and P_soc respond to both inputs.
    * relative degree one for CA50 and IMEP (CB invertible), minimum phase
      (transmission zeros 0.43 and 0.17).
    * operating point x0 = [7 CAD aTDC, 900 K, 2500 kPa, 560 kPa], u0 = [40 CAD bTDC, 18 mg].
    """
    A = [[0.30, -0.010, 0.0010, 0.0005],
         [-2.0, 0.35, 0.010, 0.10],
         [-5.0, 0.50, 0.20, 0.30],
         [-1.0, 0.02, 0.005, 0.15]]
    B = [[0.15, -0.30],
         [0.80, 6.0],
         [3.0, 15.0],
         [-1.5, 33.0]]
    C = [[1.0, 0.0, 0.0, 0.0],
         [0.0, 0.0, 0.0, 1.0]]
    return LinearModel(
        A=A, B=B, C=C,
        x0=[7.0, 900.0, 2500.0, 560.0], u0=[40.0, 18.0],
        states=["CA50", "T_soc", "P_soc", "IMEP"], inputs=["SOI", "FQ"],
        outputs=["CA50", "IMEP"],
        units={"CA50": "CAD aTDC", "T_soc": "K", "P_soc": "kPa", "IMEP": "kPa",
               "SOI": "CAD bTDC", "FQ": "mg/cycle"},
        meta={"source": "synthetic_rcci_model()", "note": "development stand-in, not identified"},
    )
