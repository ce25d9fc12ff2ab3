"""Test plant FMU with third-party names: inputs ``soi``, ``fuel``; outputs ``ca50``, ``imep_bar`` [bar].

A static linear map around the RCCI operating point (CA50 5.6 CAD, IMEP
599 kPa at SOI 40, FQ 19), IMEP reported in bar. Used with a connection map
(IMEP [kPa] = 100 * imep_bar) by tests/test_master.py.
"""
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Initial


class CosimTestBarPlant(Fmi2Slave):
    description = "linear test engine with IMEP in bar"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.soi = 40.0
        self.fuel = 19.0
        self.ca50 = 5.6
        self.imep_bar = 5.99
        for name in ("soi", "fuel"):
            self.register_variable(Real(name, causality=Fmi2Causality.input))
        for name in ("ca50", "imep_bar"):
            self.register_variable(Real(name, causality=Fmi2Causality.output, variability=Fmi2Variability.discrete,
                                        initial=Fmi2Initial.exact))

    def do_step(self, current_time, step_size):
        self.ca50 = 5.6 + 0.277 * (self.soi - 40.0) - 0.662 * (self.fuel - 19.0)
        self.imep_bar = (599.0 + 0.024 * (self.soi - 40.0) + 31.9 * (self.fuel - 19.0)) / 100.0
        return True
