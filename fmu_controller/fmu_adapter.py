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
* the variables, their order, units and start values are the table of
  :mod:`fmu_controller.controller_variables` (shared with the native FMUs);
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

from pythonfmu import DefaultExperiment

from fmu_common import CycleClock, CycleSlave, is_finite_number
from fmu_common.variables import pythonfmu_variable
from fmu_controller.controller import CycleController
from fmu_controller.controller_variables import (AUTHOR, DESIGN_MODEL_FILE, N_E_DEFAULT, OUTPUTS, PREVIEW_INPUTS,
                                                 SETTINGS_PARAMETERS, VERSION, default_settings, design_description,
                                                 preview_names, process_std_names, settings_field, start_values,
                                                 variables)
from fmu_controller.linear_model import LinearModel
from fmu_controller.settings import ControllerSettings

#: the bundled linear model, relative to the FMU's resources folder (at build
#: time and at run time alike: pythonfmu passes that folder to the slave)
MODEL_IN_RESOURCES = Path("fmu_controller") / "data" / DESIGN_MODEL_FILE


class ControllerSlave(CycleSlave):
    """Adapter over :class:`CycleController`; subclasses set :attr:`law`."""

    law: ClassVar[str] = ""
    author = AUTHOR
    version = VERSION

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
        defaults = default_settings(self._model)
        starts = start_values(self._model, defaults)
        period = 120.0 / N_E_DEFAULT
        self.default_experiment = DefaultExperiment(start_time=0.0, stop_time=100 * period, step_size=period)
        self._controller = None  # built from the parameters in initialize_model
        self._preview = {base: [starts[name] for name in preview_names(base)] for base in PREVIEW_INPUTS}
        self._process_std = [starts[name] for name in process_std_names(self._model)]
        self._clock = CycleClock(0.0, period)
        self._cycle = 0
        self._warned_multi = False
        # the variable table (fmu_controller.controller_variables), in value-reference order; the preview
        # inputs and process_std[j] are elements of the lists above
        items = {name: (values, j) for values, names in
                 [*((self._preview[b], preview_names(b)) for b in PREVIEW_INPUTS),
                  (self._process_std, process_std_names(self._model))] for j, name in enumerate(names)}
        for v in variables(self._model):
            if v.name not in items:
                setattr(self, v.name, starts[v.name])
            self.add(pythonfmu_variable(v), v.unit, slot=items.get(v.name))

    def _settings(self) -> ControllerSettings:
        return ControllerSettings(process_std=tuple(self._process_std), **{
            settings_field(name): getattr(self, name) for name in SETTINGS_PARAMETERS})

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

