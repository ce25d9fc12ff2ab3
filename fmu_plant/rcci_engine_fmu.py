"""FMI 2.0 co-simulation adapter ``RCCIEngine`` over :mod:`fmu_plant.engine`.

Interface contract (names other FMUs and masters rely on):

* inputs ``SOI`` [CAD bTDC], ``FQ`` [mg/cycle]
* outputs ``CA50`` [CAD aTDC], ``IMEP`` [kPa], ``T_soc`` [K], ``P_soc`` [kPa],
  ``SOC`` [CAD aTDC], ``misfire`` (Boolean), ``cycle`` (Integer, completed cycles)
* parameters ``PR`` [%], ``T_in`` [K], ``P_in`` [kPa], ``N_e`` [rpm],
  ``cv_CA50`` [CAD], ``cv_IMEP`` [kPa], ``noise_CA50`` [CAD], ``noise_IMEP`` [kPa],
  ``seed``

Timing (see :mod:`fmu_common.slave`): the inputs of a cycle are latched at
the first ``doStep`` that begins in it; a cycle's outputs appear at its end.

Bad input (documented in the docs, "Our FMUs"):

* NaN/inf ``SOI`` or ``FQ`` -> ``fmi2Discard`` with a message naming the input;
* ``SOI`` outside [0, 90] CAD bTDC or ``FQ`` outside [0, FQ_max] mg -> clamped
  to the range with a logged warning (the injector's physical window);
* invalid parameters (NaN, ``N_e <= 0``, ``T_in <= 0``, ``PR`` outside
  [0, 100], negative standard deviations, ...) -> an error naming the
  parameter is logged at ``fmi2ExitInitializationMode`` and every
  ``fmi2DoStep`` returns ``fmi2Discard`` with that message (no exception may
  reach pythonfmu, see :mod:`fmu_common.slave`).

FMU state (fmi2GetFMUstate/SetFMUstate, serializable; see
:mod:`fmu_common.slave`): besides the variables it holds the engine model's
residual-gas temperature, its cycle count and the random generator's state
(cyclic variability and measurement noise), the cycle clock, the inputs
latched for the cycle in progress and the clamping-warning bookkeeping.
"""
from __future__ import annotations

from pythonfmu import DefaultExperiment

from fmu_common import CycleClock, CycleSlave, is_finite_number
from fmu_common.variables import pythonfmu_variable
from fmu_plant import engine_variables
from fmu_plant.engine import (
    FQ_LIMITS,
    SOI_LIMITS,
    OperatingConditions,
    RCCIEngineModel,
    Variability,
    cycle_period,
)
from fmu_plant.engine_variables import CYCLE_OUTPUTS, VARIABLES


class RCCIEngine(CycleSlave):
    """Cycle-by-cycle RCCI engine (GM 2.0 L, iso-octane/n-heptane), see MODEL.md."""

    description = engine_variables.DESCRIPTION
    author = engine_variables.AUTHOR
    version = engine_variables.VERSION
    initial_dependencies = engine_variables.INITIAL_DEPENDENCIES

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        conditions, variability = OperatingConditions(), Variability()
        self.default_experiment = DefaultExperiment(**engine_variables.default_experiment())
        for variable in VARIABLES:  # inputs and parameters at the table's start values
            if variable.start is not None:
                setattr(self, variable.name, (int if variable.type == "Integer" else float)(variable.start))
        self.misfire = False
        self._model = RCCIEngineModel(conditions, variability)
        self._publish(self._model.reset(self.SOI, self.FQ))
        self._clock = CycleClock(0.0, cycle_period(conditions.N_e))
        self._latched = None
        self._clamping = set()

        for variable in VARIABLES:  # fmu_plant/engine_variables.py: value reference = position
            self.add(pythonfmu_variable(variable), variable.unit)

    # -- CycleSlave ---------------------------------------------------------------
    def initialize_model(self) -> None:
        conditions, variability = self._settings()
        self._model = RCCIEngineModel(conditions, variability)  # validates, naming a bad parameter
        inputs = self._read_inputs()
        if inputs is None:
            raise ValueError("the initial inputs must be finite numbers")
        self._publish(self._model.reset(*inputs))
        self._clock = CycleClock(self.start_time, cycle_period(conditions.N_e))
        self.cycle = 0
        self._latched = None

    def advance(self, current_time: float, t_end: float) -> bool:
        if self._latched is None:  # the cycle in progress starts with this step
            self._latched = self._read_inputs()
        due = self._clock.cycles_due(t_end)
        on_boundary = abs(t_end - self._clock.end_time(due)) <= 1e-9 * max(1.0, abs(t_end))
        while self.cycle < due:
            if self._latched is None:
                return False  # _read_inputs logged which input was bad
            self._publish(self._model.step(*self._latched))
            self.cycle += 1
            # the next cycle starts inside this step, unless the step ends where this cycle does: then the
            # next step latches
            self._latched = self._read_inputs() if self.cycle < due or not on_boundary else None
        if on_boundary:
            self._latched = None
        return True

    # -- FMU state ---------------------------------------------------------------
    def model_state(self) -> dict:
        return {
            "engine": self._model.get_state(),
            "clock": self._clock.get_state(),
            "latched": None if self._latched is None else list(self._latched),
            "clamping": sorted(self._clamping),
        }

    def restore_model_state(self, state: dict) -> None:
        engine, latched = state["engine"], state["latched"]
        clock = CycleClock.from_state(state["clock"])
        if latched is not None:
            latched = tuple(float(v) for v in latched)
            if len(latched) != 2 or not all(is_finite_number(v) for v in latched):
                raise ValueError(f"latched inputs {state['latched']!r}: need two finite numbers (SOI, FQ)")
        clamping = {str(name) for name in state["clamping"]}
        # the parameters are already restored: rebuild the model if they are not the ones it was built with
        conditions, variability = self._settings()
        model = self._model
        if model.conditions != conditions or model.variability != variability:
            model = RCCIEngineModel(conditions, variability)
        model.set_state(engine)
        self._model, self._clock, self._latched, self._clamping = model, clock, latched, clamping

    # -- helpers ----------------------------------------------------------------
    def _settings(self):
        """(OperatingConditions, Variability) of the current parameter values (not yet validated)."""
        conditions = OperatingConditions(PR=self.PR, T_in=self.T_in, P_in=self.P_in, N_e=self.N_e)
        variability = Variability(
            cv_CA50=self.cv_CA50, cv_IMEP=self.cv_IMEP,
            noise_CA50=self.noise_CA50, noise_IMEP=self.noise_IMEP, seed=int(self.seed),
        )
        return conditions, variability

    def _read_inputs(self):
        """Finite inputs clamped to the injector window, or None (logged)."""
        values = []
        for name, (low, high) in (("SOI", SOI_LIMITS), ("FQ", FQ_LIMITS)):
            value = getattr(self, name)
            if not is_finite_number(value):
                self.log_error(f"RCCIEngine: input {name} = {value!r} at cycle {self.cycle + 1}: not a finite number")
                return None
            value = float(value)
            clamped = min(max(value, low), high)
            if clamped != value:
                if name not in self._clamping:
                    self.log_warning(
                        f"RCCIEngine: input {name} = {value:g} outside [{low:g}, {high:g}] at cycle "
                        f"{self.cycle + 1}: clamped to {clamped:g} (warned once per excursion)"
                    )
                self._clamping.add(name)
            else:
                self._clamping.discard(name)
            values.append(clamped)
        return tuple(values)

    def _publish(self, result) -> None:
        for name in CYCLE_OUTPUTS:
            setattr(self, name, float(getattr(result, name)))
        self.misfire = bool(result.misfire)
