"""pythonfmu script of the ``PSSC`` FMU: predictive second-order sliding control (Eq. 20)."""
from fmu_controller.fmu_adapter import ControllerSlave


class PSSC(ControllerSlave):
    """PSSC (Eq. 20) with a Kalman filter for T_soc and P_soc; see fmu_adapter."""

    description = "Predictive second-order sliding controller (Amini et al., ACC 2018, Eq. 20) for CA50 and IMEP"
    law = "pssc"

    def __init__(self, **kwargs):
        # A slave class whose body defines no method crashes pythonfmu 0.7 from the
        # second or third instance in one process on (measured); keep this method.
        super().__init__(**kwargs)
