"""The controller FMUs' variables (PSSC, DSMC, PSSCplus): one table for the pythonfmu FMUs and the native ones.

:func:`variables` gives the table of a design model in value-reference order (the pythonfmu adapter
registers it in that order; the native build writes both modelDescriptions and the C table from it):

* inputs ``CA50``, ``IMEP`` (measured), ``CA50_ref``, ``IMEP_ref`` (targets of the command's cycle);
* outputs ``SOI``, ``FQ`` (commands for the next cycle), ``CA50_adm``, ``IMEP_adm``, ``T_soc_est``,
  ``P_soc_est``, ``solve_time``, ``status`` (bits of :class:`fmu_controller.controller.Status`);
* parameters as :class:`fmu_controller.settings.ControllerSettings` (``lambda`` is its ``lam``), plus
  ``N_e`` [rpm] for the cycle clock;
* the preview inputs ``CA50_ref_preview[j]``, ``IMEP_ref_preview[j]``, j = 1 .. MAX_PREVIEW;
* ``steady_map``, then the filter's process noise per design-model state ``process_std[j]``.

The groups keep the order in which they were added to the FMUs, so value references never move.
Start values (:func:`start_values`) follow the design model (operating point, design box) and the
controller's preset (:data:`CONTROLLERS`). In the native FMUs the parameters that change the design
are fixed at build (:func:`native_variables`): everything but :data:`RUNTIME_PARAMETERS`.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Dict, Mapping, Tuple

from fmu_common.variables import Variable
from fmu_controller.controller import Status, model_process_std, operating_point_output
from fmu_controller.linear_model import LinearModel
from fmu_controller.settings import MAX_PREVIEW, ControllerSettings

N_E_DEFAULT = 1000.0  # rpm, the paper's operating point
#: file name of the design model our controllers are built on (fmu_controller/data/)
DESIGN_MODEL_FILE = "rcci_linear.json"
AUTHOR = "rcci-cosim"
VERSION = "0.1.0"

INPUTS = {
    "CA50": ("measured CA50 of the cycle just completed [CAD aTDC]", "CAD"),
    "IMEP": ("measured IMEP of the cycle just completed [kPa]", "kPa"),
    "CA50_ref": ("CA50 target [CAD aTDC]", "CAD"),
    "IMEP_ref": ("IMEP target [kPa]", "kPa"),
}
OUTPUTS = {
    "SOI": ("start of injection command for the next cycle [CAD bTDC]", "CAD"),
    "FQ": ("fuel quantity command for the next cycle [mg/cycle]", "mg"),
    "CA50_adm": ("admissible CA50 reference y~_d (Eq. 20) [CAD aTDC]", "CAD"),
    "IMEP_adm": ("admissible IMEP reference y~_d (Eq. 20) [kPa]", "kPa"),
    "T_soc_est": ("Kalman estimate of T_soc [K]; NaN if the design model has no T_soc state", "K"),
    "P_soc_est": ("Kalman estimate of P_soc [kPa]; NaN if the design model has no P_soc state", "kPa"),
    "solve_time": ("wall-clock time of the last control computation [s]", "s"),
}
#: the ``status`` output's description: its bits by value and ``Status`` name (a master reads them here)
STATUS_DESCRIPTION = "bit set, 0 = normal: " + ", ".join(
    f"{int(flag)} {name}" for name, flag in Status.__members__.items() if flag)
#: parameter -> (description, unit); types follow ControllerSettings' defaults
PARAMETERS = {
    "N": ("prediction horizon [cycles]", None),
    "beta_CA50": ("beta of the CA50 sliding variable (Eq. 5), |beta| < 1", None),
    "beta_IMEP": ("beta of the IMEP sliding variable (Eq. 5), |beta| < 1", None),
    "SOI_min": ("lower SOI bound [CAD bTDC]", "CAD"),
    "SOI_max": ("upper SOI bound [CAD bTDC]", "CAD"),
    "FQ_min": ("lower FQ bound [mg/cycle]", "mg"),
    "FQ_max": ("upper FQ bound [mg/cycle]", "mg"),
    "CA50_min": ("lower CA50 bound [CAD aTDC]", "CAD"),
    "CA50_max": ("upper CA50 bound [CAD aTDC]", "CAD"),
    "IMEP_min": ("lower IMEP bound [kPa]", "kPa"),
    "IMEP_max": ("upper IMEP bound [kPa]", "kPa"),
    "lambda": ("contraction of the steady-state constraints of the terminal set (0 < lambda < 1)", None),
    "objective": ("PSSC objective: 'socp' (exact ||Xi||_2, clarabel) or 'qp' (||Xi||_2^2)", None),
    "solver": ("QP solver (a qpsolvers backend name, e.g. daqp)", None),
    "offset_free": ("disturbance estimate in the filter (off = as in the paper)", None),
}
N_E = ("N_e", "engine speed [rpm]; one cycle lasts 120/N_e s", "rpm")
#: parameters after N_e
LATER_PARAMETERS = {
    "delay_cycles": ("loop delay assumed [cycles] from a measurement to the application of the command "
                     "computed from it: 1 = Gauss-Seidel master (plant first), 2 = Jacobi masters "
                     "(Simulink, fmpy.ssp); the controller predicts through the extra cycles", None),
    "preview": (f"preview targets used beyond the command's target (0 .. {MAX_PREVIEW}; 0 = constant targets, "
                "as without preview inputs): the PSSC uses min(preview, N - 1), the DSMC takes Eq. 7's "
                "H(k) from the previous target if preview >= 1", None),
    "xi_weight_CA50": ("weight W of the CA50 sliding variables in Eq. 20's ||W Xi|| [1/CAD] (paper: 1)", None),
    "xi_weight_IMEP": ("weight W of the IMEP sliding variables in Eq. 20's ||W Xi|| [1/kPa] (paper: 1)", None),
    "offset_weight_CA50": ("weight c of |CA50~ - CA50_ref| in Eq. 20's offset cost [1/CAD] (paper: 1)", None),
    "offset_weight_IMEP": ("weight c of |IMEP~ - IMEP_ref| in Eq. 20's offset cost [1/kPa] (paper: 1)", None),
    "track_weight_CA50": ("PSSC+: weight of the CA50 tracking errors y - y_d over the horizon [1/CAD] "
                          "(0 = Eq. 20)", None),
    "track_weight_IMEP": ("PSSC+: weight of the IMEP tracking errors y - y_d over the horizon [1/kPa] "
                          "(0 = Eq. 20)", None),
    "process_std_CA50": ("Kalman filter: process noise std. dev. entering through CA50 per cycle [CAD]", "CAD"),
    "process_std_IMEP": ("Kalman filter: process noise std. dev. entering through IMEP per cycle [kPa]", "kPa"),
    "meas_std_CA50": ("Kalman filter: CA50 measurement noise std. dev. [CAD]", "CAD"),
    "meas_std_IMEP": ("Kalman filter: IMEP measurement noise std. dev. [kPa]", "kPa"),
    "dist_std_CA50": ("Kalman filter: per-cycle random walk of the CA50 output disturbance [CAD] "
                      "(offset_free only)", "CAD"),
    "dist_std_IMEP": ("Kalman filter: per-cycle random walk of the IMEP output disturbance [kPa] "
                      "(offset_free only)", "kPa"),
    "move_weight_SOI": ("PSSC+: weight of the SOI moves u(k+i) - u(k+i-1) over the horizon [1/CAD] "
                        "(0 = Eq. 20)", None),
    "move_weight_FQ": ("PSSC+: weight of the FQ moves u(k+i) - u(k+i-1) over the horizon [1/mg] "
                       "(0 = Eq. 20)", None),
}
#: preview inputs: name pattern -> (description, unit); j = 1 .. MAX_PREVIEW
PREVIEW_INPUTS = {
    "CA50_ref_preview": ("CA50 target {j} cycle(s) after CA50_ref's cycle [CAD aTDC]", "CAD"),
    "IMEP_ref_preview": ("IMEP target {j} cycle(s) after IMEP_ref's cycle [kPa]", "kPa"),
}
#: parameters after the preview inputs
LAST_PARAMETERS = {
    "steady_map": ("PSSC+: correct the design model's output by the plant's steady-state map in the model "
                   "(key steady_state_map, from rcci-cosim linearize): the filter and the targets along the "
                   "horizon allow for the model's error at each input (off = the model alone; no effect with a "
                   "model without a map)", None),
}
#: every ControllerSettings parameter of the FMUs, in table order (process_std[j] follow per model state)
SETTINGS_PARAMETERS = (*PARAMETERS, *LATER_PARAMETERS, *LAST_PARAMETERS)
#: unit of a design-model state by its base name (``SOI[k-1]``: SOI's); other states: none
STATE_UNITS = {"CA50": "CAD", "SOI": "CAD", "IMEP": "kPa", "P_soc": "kPa", "T_soc": "K", "FQ": "mg"}
#: parameters that do not change the design (matrices, gains, sets): settable in the native FMUs too
RUNTIME_PARAMETERS = ("N_e", "delay_cycles", "preview")

#: FMU parameter -> start value of the PSSC+ (other parameters: the PSSC's defaults)
PSSC_PLUS = {
    "preview": 10,                 # every preview input given (the PSSC uses N - 1 = 4 of them)
    "track_weight_CA50": 1.0,      # 1/CAD: tracking errors y - y_d over the horizon, scaled as Xi
    "track_weight_IMEP": 0.1,      # 1/kPa
    "move_weight_SOI": 0.03,       # 1/CAD: input moves over the horizon (anticipation, pssc.py)
    "move_weight_FQ": 0.2,         # 1/mg
    "offset_free": True,           # output-disturbance estimate: no steady-state offset
    "meas_std_CA50": 0.1,          # CAD: a noise-free plant (noise_CA50 = 0); floor of the filter
    "meas_std_IMEP": 1.0,          # kPa
    "dist_std_CA50": 1.0,          # CAD per cycle: the disturbance estimate settles in a few cycles
    "dist_std_IMEP": 10.0,         # kPa per cycle
    "steady_map": True,            # the model's error at each input from the plant's steady-state map
}


@dataclass(frozen=True)
class ControllerKind:
    """One of our controller FMUs: its law, description and parameter preset."""

    name: str  # modelName = modelIdentifier
    law: str  # ControllerSettings.law
    description: str
    preset: Mapping[str, object]  # FMU parameter -> start value other than ControllerSettings' default


CONTROLLERS: Dict[str, ControllerKind] = {k.name: k for k in (
    ControllerKind("PSSC", "pssc", "Predictive second-order sliding controller (Amini et al., ACC 2018, Eq. 20) "
                   "for CA50 and IMEP", {}),
    ControllerKind("DSMC", "dsmc", "Second-order discrete sliding mode controller (Amini et al., ACC 2018, Eq. 7) "
                   "for CA50 and IMEP", {}),
    ControllerKind("PSSCplus", "pssc", "PSSC+ for CA50 and IMEP: the PSSC of Amini et al. (ACC 2018, Eq. 20) "
                   "with preview, a tracking-error and input-move cost and an offset-free Kalman filter", PSSC_PLUS),
)}

_TYPES = {bool: "Boolean", int: "Integer", float: "Real", str: "String"}


def preview_names(base: str) -> list:
    """Structured names of one target's preview inputs: ``base[1]`` .. ``base[MAX_PREVIEW]``."""
    return [f"{base}[{j}]" for j in range(1, MAX_PREVIEW + 1)]


def settings_field(parameter: str) -> str:
    """ControllerSettings field of an FMU parameter ('lambda' is a Python keyword)."""
    return "lam" if parameter == "lambda" else parameter


def process_std_names(model: LinearModel) -> list:
    """``process_std[1]`` .. ``process_std[n]``: the filter's process noise per design-model state."""
    return [f"process_std[{j}]" for j in range(1, model.n + 1)]


def default_settings(model: LinearModel, preset: Mapping[str, object] = ()) -> ControllerSettings:
    """ControllerSettings' defaults, the bounds at the model's design box
    (:meth:`LinearModel.design_bounds`), then ``preset`` (FMU parameter names)."""
    s = dataclasses.replace(ControllerSettings(), **model.design_bounds())
    return dataclasses.replace(s, **{settings_field(k): v for k, v in dict(preset).items()})


def variables(model: LinearModel) -> Tuple[Variable, ...]:
    """The table of a controller FMU on ``model``, in value-reference order (starts: :func:`start_values`)."""
    defaults = ControllerSettings()

    def parameter(name, text, unit):
        return Variable(name, _TYPES[type(getattr(defaults, settings_field(name)))], "parameter", text, unit)

    table = [Variable(n, "Real", "input", t, u) for n, (t, u) in INPUTS.items()]
    table += [Variable(n, "Real", "output", t, u) for n, (t, u) in OUTPUTS.items()]
    table.append(Variable("status", "Integer", "output", STATUS_DESCRIPTION))
    table += [parameter(n, t, u) for n, (t, u) in PARAMETERS.items()]
    table.append(Variable(N_E[0], "Real", "parameter", N_E[1], N_E[2]))
    table += [parameter(n, t, u) for n, (t, u) in LATER_PARAMETERS.items()]
    for base, (text, unit) in PREVIEW_INPUTS.items():
        table += [Variable(name, "Real", "input", text.format(j=j), unit)
                  for j, name in enumerate(preview_names(base), start=1)]
    table += [parameter(n, t, u) for n, (t, u) in LAST_PARAMETERS.items()]
    for name, state in zip(process_std_names(model), model.states):
        table.append(Variable(name, "Real", "parameter", f"Kalman filter: process noise std. dev. of the design "
                              f"model's state {state} per cycle (default: the model's)",
                              STATE_UNITS.get(state.split("[")[0])))
    return tuple(table)


def start_values(model: LinearModel, settings: ControllerSettings, n_e: float = N_E_DEFAULT) -> Dict[str, object]:
    """name -> start value of every variable of :func:`variables`: inputs at the model's operating point,
    outputs at :func:`operating_point_output`, parameters from ``settings`` (``process_std[j]``: its
    ``process_std`` or the model's, :func:`model_process_std`)."""
    y0 = dict(zip(model.outputs, model.y0))
    out = operating_point_output(model, settings)
    starts: Dict[str, object] = {"CA50": float(y0["CA50"]), "IMEP": float(y0["IMEP"]),
                                 "CA50_ref": float(y0["CA50"]), "IMEP_ref": float(y0["IMEP"])}
    starts.update({name: float(getattr(out, name)) for name in OUTPUTS})
    starts["status"] = int(out.status)
    starts.update({name: getattr(settings, settings_field(name)) for name in SETTINGS_PARAMETERS})
    starts["N_e"] = float(n_e)
    for base in PREVIEW_INPUTS:
        starts.update({name: starts[base.replace("_preview", "")] for name in preview_names(base)})
    pstd = settings.process_std if settings.process_std is not None else model_process_std(model)
    starts.update({name: float(x) for name, x in zip(process_std_names(model), pstd)})
    return starts


def native_variables(model: LinearModel) -> Tuple[Variable, ...]:
    """The native FMUs' table: :func:`variables` with every parameter but :data:`RUNTIME_PARAMETERS` fixed at
    build (a constant with its value)."""
    return tuple(dataclasses.replace(v, constant=True) if v.causality == "parameter"
                 and v.name not in RUNTIME_PARAMETERS else v for v in variables(model))


def settings_from_parameters(model: LinearModel, law: str, values: Mapping[str, object]) -> ControllerSettings:
    """ControllerSettings of a controller on ``model`` whose FMU parameters are ``values`` (every parameter of
    :func:`variables`; ``N_e`` is the clock's, not a setting)."""
    pstd = tuple(float(values[name]) for name in process_std_names(model))
    return ControllerSettings(law=law, process_std=pstd,
                              **{settings_field(name): values[name] for name in SETTINGS_PARAMETERS})




def design_description(law: str, model: LinearModel) -> str:
    """An FMU's description: the law, the design model and the engine it was identified from."""
    source = model.meta.get("design_source") or {}
    plant = model.meta.get("plant") or {}
    text = f"{law}; design model {source.get('file', DESIGN_MODEL_FILE)}"
    if plant.get("model_name"):
        text += f" identified from the engine FMU {plant['model_name']}"
        if plant.get("guid"):
            text += f" (GUID {plant['guid']})"
    if model.meta.get("physical_states") is False:
        text += "; black-box states: T_soc_est and P_soc_est are NaN"
    return text
