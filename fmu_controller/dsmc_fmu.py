"""pythonfmu script of the ``DSMC`` FMU: second-order discrete sliding mode control (Eq. 7)."""
from fmu_controller.controller_variables import CONTROLLERS
from fmu_controller.fmu_adapter import ControllerSlave


class DSMC(ControllerSlave):
    """Second-order DSMC (Eq. 7) with input saturation and a Kalman filter; see fmu_adapter."""

    description = CONTROLLERS["DSMC"].description
    law = CONTROLLERS["DSMC"].law

    def __init__(self, **kwargs):
        # A slave class whose body defines no method crashes pythonfmu 0.7 from the
        # second or third instance in one process on (measured); keep this method.
        super().__init__(**kwargs)
