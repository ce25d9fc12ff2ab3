"""pythonfmu script of the ``PSSCplus`` FMU (``--controller PSSC+``): our PSSC with the PSSC+ preset.

Beyond the paper: the PSSC FMU's code with other parameter defaults
(:data:`PSSC_PLUS`; the docs' "Our FMUs" page, "The PSSC+ preset"): all the preview it is
given, a tracking-error and an input-move cost over the horizon, the offset-free filter and
filter noise for a noise-free plant, and the design model corrected by the plant's steady-state map
(``steady_map``, :mod:`fmu_controller.steady_map`). A master may still set every parameter.
"""
from fmu_controller.fmu_adapter import ControllerSlave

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


class PSSCplus(ControllerSlave):
    """PSSC (Eq. 20) plus preview, tracking and move cost and offset-free filter; see fmu_adapter."""

    description = ("PSSC+ for CA50 and IMEP: the PSSC of Amini et al. (ACC 2018, Eq. 20) with preview, a "
                   "tracking-error and input-move cost and an offset-free Kalman filter")
    law = "pssc"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        for name, value in PSSC_PLUS.items():
            setattr(self, name, value)
