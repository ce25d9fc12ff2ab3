"""pythonfmu script of the ``PSSC`` FMU: predictive second-order sliding control (Eq. 20)."""
from fmu_controller.controller_variables import CONTROLLERS
from fmu_controller.fmu_adapter import ControllerSlave


class PSSC(ControllerSlave):
    """PSSC (Eq. 20) with a Kalman filter for T_soc and P_soc; see fmu_adapter."""

    description = CONTROLLERS["PSSC"].description
    law = CONTROLLERS["PSSC"].law

    def __init__(self, **kwargs):
        # A slave class whose body defines no method crashes pythonfmu 0.7 from the
        # second or third instance in one process on (measured); keep this method.
        super().__init__(**kwargs)
