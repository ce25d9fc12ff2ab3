"""pythonfmu script of the ``PSSCplus`` FMU (``--controller PSSC+``): our PSSC with the PSSC+ preset.

Beyond the paper: the PSSC FMU's code with other parameter defaults
(:data:`fmu_controller.controller_variables.PSSC_PLUS`; the docs' "Our FMUs" page, "The PSSC+ preset"): all the preview it is
given, a tracking-error and an input-move cost over the horizon, the offset-free filter and
filter noise for a noise-free plant, and the design model corrected by the plant's steady-state map
(``steady_map``, :mod:`fmu_controller.steady_map`). A master may still set every parameter.
"""
from fmu_controller.controller_variables import CONTROLLERS, PSSC_PLUS
from fmu_controller.fmu_adapter import ControllerSlave

__all__ = ["PSSCplus", "PSSC_PLUS"]


class PSSCplus(ControllerSlave):
    """PSSC (Eq. 20) plus preview, tracking and move cost and offset-free filter; see fmu_adapter."""

    description = CONTROLLERS["PSSCplus"].description
    law = CONTROLLERS["PSSCplus"].law

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        for name, value in PSSC_PLUS.items():
            setattr(self, name, value)
