"""A third-party engine FMU in C for the "bring your own engine" tests (built with tests/cfmu.py).

Not our model and not our conventions: its own names (``soi_deg``,
``fuel_mg``, ``ca50_deg``, ``imep_bar``, ``speed``), units ``deg``, ``bar``
and ``1/min`` WITHOUT ``UnitDefinitions``, another operating point (SOI 25
deg, 30 mg, 1500 1/min: CA50 12 deg, IMEP 8 bar) and other gains, only CA50
and IMEP as outputs, and cycle-to-cycle coupling through a hidden residual
state ``z`` and the previous CA50. Per cycle (``ds``, ``df``: input deviations
from the operating point; ``z``, ``c`` the values after the previous cycle)::

    ca50 = 12 - 0.3 ds + 0.1 df - 4 z + 0.3 (c - 12)                       [deg aTDC]
    imep = 8 + 0.02 ds + 0.25 df - 0.004 df^2 + 1.5 z - 0.01 (c - 12)        [bar]
    z'   = 0.5 z + 0.04 ds + 0.02 df

(mildly nonlinear in the fuel). ``noise`` [bar] adds seeded uniform noise to
IMEP. The same source builds as FMI 2.0 and FMI 3.0 (:func:`build`).
"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from cfmu import Var, build_fmu

NAME = "ForeignEngine"
VARIABLES = [
    Var("soi_deg", "input", start=25.0, unit="deg"),
    Var("fuel_mg", "input", start=30.0, unit="mg"),
    Var("ca50_deg", "output", start=12.0, unit="deg"),
    Var("imep_bar", "output", start=8.0, unit="bar"),
    Var("speed", "parameter", start=1500.0, unit="1/min", variability="fixed"),
    Var("noise", "parameter", start=0.0, unit="bar", variability="fixed"),
]
# v[0] soi, v[1] fuel, v[2] ca50, v[3] imep, v[4] speed, v[5] noise; slots 6: z, 7: noise generator state
STEP = r"""
    double ds = v[0] - 25.0, df = v[1] - 30.0, z = v[6], c = v[2];
    v[2] = 12.0 - 0.3 * ds + 0.1 * df - 4.0 * z + 0.3 * (c - 12.0);
    v[3] = 8.0 + 0.02 * ds + 0.25 * df - 0.004 * df * df + 1.5 * z - 0.01 * (c - 12.0);
    v[6] = 0.5 * z + 0.04 * ds + 0.02 * df;
    if (v[5] > 0) { v[7] = fmod(v[7] * 16807.0, 2147483647.0); v[3] += v[5] * (2.0 * v[7] / 2147483647.0 - 1.0); }
    if (!(v[4] > 0)) { log_error(inst, "speed must be > 0"); return 3; }
    return 0;
"""
INIT = "v[6] = 0.0; v[7] = 12345.0;"
#: the connection map of plain renames (no scale, no offset): units are converted by meaning
MAP = """[plant]
SOI = "soi_deg"
FQ = "fuel_mg"
CA50 = "ca50_deg"
IMEP = "imep_bar"
N_e = "speed"
"""


#: the contract names of the map's renames (for a twin that needs no map)
CONTRACT_NAMES = {"soi_deg": "SOI", "fuel_mg": "FQ", "ca50_deg": "CA50", "imep_bar": "IMEP", "speed": "N_e"}


def build(out_dir, fmi_version: str = "2.0", contract_names: bool = False, units: bool = True, **kwargs) -> Path:
    """``out_dir/ForeignEngine.fmu`` (pass ``binaries=()`` and ``sources=True`` for a source-only FMU);
    ``contract_names``: the same engine under the contract's names (units still deg, bar, 1/min);
    ``units=False``: no variable declares a unit (as pythonfmu3 writes them)."""
    variables = [replace(v, name=CONTRACT_NAMES.get(v.name, v.name)) for v in VARIABLES] if contract_names \
        else VARIABLES
    if not units:
        variables = [replace(v, unit=None) for v in variables]
    return build_fmu(out_dir, NAME, variables, init=INIT, step=STEP, fmi_version=fmi_version, extra_slots=2,
                     step_size=120.0 / 1500.0, **kwargs)


def write_map(out_dir) -> Path:
    path = Path(out_dir) / "foreign_map.toml"
    path.write_text(MAP)
    return path
