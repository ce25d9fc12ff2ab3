"""Test controller FMU: SOI := measured CA50 + 1, FQ := IMEP_ref (each doStep).

With the identity plant, SOI counts the loop delay: it grows by 1 per cycle
under Gauss-Seidel (1 cycle delay) and by 1 every 2 cycles under Jacobi.
"""
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Initial


class CosimTestCounterController(Fmi2Slave):
    description = "counter test controller"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.CA50 = self.IMEP = self.CA50_ref = self.IMEP_ref = 0.0
        self.SOI = self.FQ = 0.0
        for name in ("CA50", "IMEP", "CA50_ref", "IMEP_ref"):
            self.register_variable(Real(name, causality=Fmi2Causality.input))
        for name in ("SOI", "FQ"):
            self.register_variable(Real(name, causality=Fmi2Causality.output, variability=Fmi2Variability.discrete,
                                        initial=Fmi2Initial.exact))

    def do_step(self, current_time, step_size):
        self.SOI = self.CA50 + 1.0
        self.FQ = self.IMEP_ref
        return True
