"""FMI 2.0 co-simulation adapter shared by the ``PSSC`` and ``DSMC`` FMUs.

One interface contract for both controllers:

* inputs ``CA50`` [CAD aTDC], ``IMEP`` [kPa] (measured), ``CA50_ref``,
  ``IMEP_ref`` (targets of the cycle the command is for) and the preview
  ``CA50_ref_preview[j]``, ``IMEP_ref_preview[j]``, j = 1 .. MAX_PREVIEW (10):
  the targets j cycles later (structured naming; used for j <= ``preview``,
  see :mod:`fmu_controller.controller` "Preview"; a master that connects
  none of them leaves ``preview = 0``)
* outputs ``SOI`` [CAD bTDC], ``FQ`` [mg/cycle] (commands for the next cycle),
  ``CA50_adm``, ``IMEP_adm`` (admissible reference; the DSMC reports its
  target), ``T_soc_est`` [K], ``P_soc_est`` [kPa], ``status`` (see
  :class:`fmu_controller.controller.Status`), ``solve_time`` [s]
* parameters as :class:`fmu_controller.controller.ControllerSettings`, plus
  ``N_e`` [rpm] for the cycle clock; ``delay_cycles`` (Integer, default 1)
  is the loop delay the controller predicts through: 1 under a Gauss-Seidel
  master (plant first, ours by default), 2 under Jacobi masters (Simulink,
  fmpy.ssp, most FMI tools), see :mod:`fmu_controller.controller`;
  ``preview`` (Integer, default 0), the weights ``xi_weight_*``,
  ``offset_weight_*`` (Eq. 20's W, c) and ``track_weight_*`` (PSSC+), the
  filter's ``process_std_*``, ``meas_std_*``, ``dist_std_*`` per output and
  ``process_std[j]`` per state j = 1 .. n of the design model (start: the
  model's own, :func:`fmu_controller.controller.model_process_std`).

The linear design model is bundled as ``fmu_controller/data/rcci_linear.json``
in the FMU's resources and read from this instance's resources folder
(``rcci-cosim build --model M.json`` bundles another model under that name;
the FMU's description names the model and the engine it was identified
from, and the bound parameters start at the model's design box,
:meth:`LinearModel.design_bounds`: read per instance from its resources, so
two controllers on different models can share one process). A model without T_soc/P_soc states (black-box) gives NaN
``T_soc_est``/``P_soc_est``: no estimate. Timing follows the plant (:mod:`fmu_common.slave`):
when a cycle end lies inside a ``doStep``, the controller reads its inputs
(the measurement of the cycle just completed) and publishes the commands
for the next cycle. A step spanning several cycles acts once, with a logged
warning, because the controller has no measurement of the cycles in between.
Invalid parameters are logged at ``fmi2ExitInitializationMode``, naming the
parameter, and every ``fmi2DoStep`` then returns ``fmi2Discard`` (see
:mod:`fmu_common.slave`). NaN measurements or targets never fail a step:
the controller reports them in ``status`` and holds a safe command.

FMU state (fmi2GetFMUstate/SetFMUstate, serializable; see
:mod:`fmu_common.slave`): besides the variables it holds the controller's
whole state (:meth:`CycleController.get_state`: filter state and covariance,
last command, pending delayed commands, previous plan, solver warm start,
cycle count) and the adapter's cycle clock. Saving resets DAQP's internal
warm start to a cold start, so that restoring is exact (see
:meth:`fmu_controller.pssc.PSSC.get_state`).
"""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import ClassVar

from pythonfmu import Boolean, DefaultExperiment, Integer, Real, String

from fmu_common import INPUT, OUTPUT, PARAMETER, CycleClock, CycleSlave, is_finite_number
from fmu_controller.controller import (MAX_PREVIEW, ControllerSettings, CycleController, Status, model_process_std,
                                       operating_point_output)
from fmu_controller.linear_model import LinearModel

#: the bundled linear model, relative to the FMU's resources folder (at build
#: time and at run time alike: pythonfmu passes that folder to the slave)
MODEL_IN_RESOURCES = Path("fmu_controller") / "data" / "rcci_linear.json"
N_E_DEFAULT = 1000.0  # rpm, the paper's operating point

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
#: parameters registered after N_e (keeps the value references of the older ones)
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
#: the status output's description: its bits, from Status
STATUS_DESCRIPTION = "bit set, 0 = normal: " + ", ".join(
    f"{int(bit)} {bit.name}" for bit in Status.__members__.values() if bit)
#: preview inputs, registered last: name pattern -> (description, unit); j = 1 .. MAX_PREVIEW
PREVIEW_INPUTS = {
    "CA50_ref_preview": ("CA50 target {j} cycle(s) after CA50_ref's cycle [CAD aTDC]", "CAD"),
    "IMEP_ref_preview": ("IMEP target {j} cycle(s) after IMEP_ref's cycle [kPa]", "kPa"),
}

#: parameters registered after the preview inputs (keeps the value references of everything before)
LAST_PARAMETERS = {
    "steady_map": ("PSSC+: correct the design model's output by the plant's steady-state map in the model "
                   "(key steady_state_map, from rcci-cosim linearize): the filter and the targets along the "
                   "horizon allow for the model's error at each input (off = the model alone; no effect with a "
                   "model without a map)", None),
}


#: unit of a design-model state by its base name (``SOI[k-1]``: SOI's); other states: none
STATE_UNITS = {"CA50": "CAD", "SOI": "CAD", "IMEP": "kPa", "P_soc": "kPa", "T_soc": "K", "FQ": "mg"}


def preview_names(base: str) -> list:
    """Structured names of one target's preview inputs: ``base[1]`` .. ``base[MAX_PREVIEW]``."""
    return [f"{base}[{j}]" for j in range(1, MAX_PREVIEW + 1)]
_TYPES = {bool: Boolean, int: Integer, float: Real, str: String}


#: the ``status`` output's description: its bits by value and ``Status`` name (a master reads them here)
STATUS_DESCRIPTION = "bit set, 0 = normal: " + ", ".join(
    f"{int(flag)} {name}" for name, flag in Status.__members__.items() if flag)


class ControllerSlave(CycleSlave):
    """Adapter over :class:`CycleController`; subclasses set :attr:`law`."""

    law: ClassVar[str] = ""
    author = "rcci-cosim"
    version = "0.1.0"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        # not Path(__file__): a second instance in the same process shares the first
        # one's cached modules, whose files may live in another (removed) folder
        self._model = LinearModel.from_json(Path(self.resources) / MODEL_IN_RESOURCES)
        # no state T_soc/P_soc (a black-box model): those estimates are NaN, documented as "no estimate"
        self.nan_outputs = frozenset(f"{x}_est" for x in ("T_soc", "P_soc") if x not in self._model.states)
        cls = type(self)  # pythonfmu writes the class attribute into modelDescription.xml
        if "_law_description" not in cls.__dict__:
            cls._law_description = cls.description
        cls.description = design_description(cls._law_description, self._model)
        # bounds follow the model's design box (a model from `linearize`; ours has none: the defaults)
        defaults = dataclasses.replace(ControllerSettings(), **self._model.design_bounds())
        for name in (*PARAMETERS, *LATER_PARAMETERS, *LAST_PARAMETERS):
            setattr(self, name, getattr(defaults, _field(name)))
        self.N_e = N_E_DEFAULT
        period = 120.0 / N_E_DEFAULT
        self.default_experiment = DefaultExperiment(start_time=0.0, stop_time=100 * period, step_size=period)
        self._controller = None  # built from the parameters in initialize_model
        y0 = dict(zip(self._model.outputs, self._model.y0))
        self.CA50 = self.CA50_ref = float(y0["CA50"])
        self.IMEP = self.IMEP_ref = float(y0["IMEP"])
        self._preview = {"CA50_ref_preview": [self.CA50_ref] * MAX_PREVIEW,
                         "IMEP_ref_preview": [self.IMEP_ref] * MAX_PREVIEW}
        self._publish(operating_point_output(self._model, defaults))
        self._clock = CycleClock(0.0, period)
        self._cycle = 0
        self._warned_multi = False

        for name, (text, unit) in INPUTS.items():
            self.add(Real(name, description=text, **INPUT), unit)
        for name, (text, unit) in OUTPUTS.items():
            self.add(Real(name, description=text, **OUTPUT), unit)
        self.add(Integer("status", description=STATUS_DESCRIPTION, **OUTPUT))
        for name, (text, unit) in PARAMETERS.items():
            kind = _TYPES[type(getattr(defaults, _field(name)))]
            self.add(kind(name, description=text, **PARAMETER), unit)
        self.add(Real("N_e", description="engine speed [rpm]; one cycle lasts 120/N_e s", **PARAMETER), "rpm")
        for name, (text, unit) in LATER_PARAMETERS.items():
            kind = _TYPES[type(getattr(defaults, _field(name)))]
            self.add(kind(name, description=text, **PARAMETER), unit)
        for base, (text, unit) in PREVIEW_INPUTS.items():
            values = self._preview[base]
            for j, name in enumerate(preview_names(base)):
                self.add(Real(name, description=text.format(j=j + 1), getter=_item_getter(values, j),
                              setter=_item_setter(values, j), **INPUT), unit)
        for name, (text, unit) in LAST_PARAMETERS.items():
            kind = _TYPES[type(getattr(defaults, _field(name)))]
            self.add(kind(name, description=text, **PARAMETER), unit)
        # the filter's process noise per model state, process_std[1] .. process_std[n] (the model's defaults)
        self._process_std = list(model_process_std(self._model))
        for j, state in enumerate(self._model.states):
            self.add(Real(f"process_std[{j + 1}]", getter=_item_getter(self._process_std, j),
                          setter=_item_setter(self._process_std, j), **PARAMETER,
                          description=f"Kalman filter: process noise std. dev. of the design model's state "
                                      f"{state} per cycle (default: the model's)"),
                     STATE_UNITS.get(state.split("[")[0]))

    def _settings(self) -> ControllerSettings:
        return ControllerSettings(process_std=tuple(self._process_std), **{
            _field(name): getattr(self, name) for name in (*PARAMETERS, *LATER_PARAMETERS, *LAST_PARAMETERS)})

    # -- CycleSlave ---------------------------------------------------------------
    def initialize_model(self) -> None:
        if not (is_finite_number(self.N_e) and float(self.N_e) > 0.0):
            raise ValueError(f"N_e = {self.N_e!r} rpm: must be a finite number > 0")
        self._controller = CycleController(self._model, self._settings(), law=self.law)
        self._publish(self._controller.initial_output())
        self._clock = CycleClock(self.start_time, 120.0 / float(self.N_e))
        self._cycle = 0

    def advance(self, current_time: float, t_end: float) -> bool:
        due = self._clock.cycles_due(t_end)
        if due > self._cycle:
            if due - self._cycle > 1 and not self._warned_multi:
                self.log_warning(f"{self.modelName}: a step spans {due - self._cycle} cycles; the controller "
                                 "acts once per doStep (it has no measurement of the cycles in between)")
                self._warned_multi = True
            pv = self._preview
            out = self._controller.step(self.CA50, self.IMEP, self.CA50_ref, self.IMEP_ref,
                                        pv["CA50_ref_preview"], pv["IMEP_ref_preview"])
            self._publish(out)
            if out.status != 0 and out.message:
                self.log_warning(f"{self.modelName}: cycle {due}: status {out.status}: {out.message}")
            self._cycle = due
        return True

    # -- FMU state ---------------------------------------------------------------
    def model_state(self) -> dict:
        return {
            "controller": None if self._controller is None else self._controller.get_state(),
            "clock": self._clock.get_state(),
            "cycle": int(self._cycle),
            "warned_multi": bool(self._warned_multi),
        }

    def restore_model_state(self, state: dict) -> None:
        clock = CycleClock.from_state(state["clock"])
        cycle, warned = int(state["cycle"]), bool(state["warned_multi"])
        controller = self._controller
        if state["controller"] is None:
            controller = None  # saved before initialization
        else:
            # the parameters are already restored: rebuild if they are not the ones it was built with
            settings = dataclasses.replace(self._settings(), law=self.law)
            if controller is None or controller.settings != settings:
                controller = CycleController(self._model, settings)
            controller.set_state(state["controller"])
        self._controller, self._clock, self._cycle, self._warned_multi = controller, clock, cycle, warned

    def to_xml(self, model_options=dict()):  # noqa: B006 (pythonfmu's signature)
        """As CycleSlave's, with structured variable names (``CA50_ref_preview[j]`` are array elements),
        and an output starting at NaN (no estimate: a black-box design model) is ``initial="calculated"``
        without a start value (XML has no NaN; FMI 2.0 allows no start there)."""
        root = super().to_xml(model_options)
        root.set("variableNamingConvention", "structured")
        for sv in root.find("ModelVariables").findall("ScalarVariable"):
            real = sv.find("Real")
            if sv.get("causality") == "output" and real is not None and real.get("start", "").lower() == "nan":
                del real.attrib["start"]
                sv.set("initial", "calculated")
        return root

    def _publish(self, out) -> None:
        for name in OUTPUTS:
            setattr(self, name, float(getattr(out, name)))
        self.status = int(out.status)


def _item_getter(values: list, j: int):
    return lambda: values[j]


def _item_setter(values: list, j: int):
    def set_item(v):
        values[j] = v
    return set_item


def design_description(law: str, model: LinearModel) -> str:
    """The FMU's description: the law, the bundled design model and the engine it was identified from."""
    source = model.meta.get("design_source") or {}
    plant = model.meta.get("plant") or {}
    text = f"{law}; design model {source.get('file', MODEL_IN_RESOURCES.name)}"
    if plant.get("model_name"):
        text += f" identified from the engine FMU {plant['model_name']}"
        if plant.get("guid"):
            text += f" (GUID {plant['guid']})"
    if model.meta.get("physical_states") is False:
        text += "; black-box states: T_soc_est and P_soc_est are NaN"
    return text


def _field(parameter: str) -> str:
    """ControllerSettings field of an FMU parameter ('lambda' is a Python keyword)."""
    return "lam" if parameter == "lambda" else parameter
