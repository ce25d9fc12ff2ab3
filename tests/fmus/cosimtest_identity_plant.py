"""Test plant FMU (bundles nothing of ours): CA50 := SOI and IMEP := FQ of the cycle.

Each doStep is one cycle. Parameters ``fail_mode`` (0 none, 1 return False =
fmi2Discard, 2 raise = fmi2Fatal; run that one in a subprocess) and
``fail_at`` (the cycle that fails). Used by tests/test_master.py.
"""
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real
from pythonfmu.enums import Fmi2Initial, Fmi2Status


class CosimTestIdentityPlant(Fmi2Slave):
    description = "identity test plant: CA50 = SOI, IMEP = FQ of the same cycle"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.SOI = 0.0
        self.FQ = 0.0
        self.CA50 = 0.0
        self.IMEP = 0.0
        self.fail_mode = 0
        self.fail_at = 0
        self.cycles_done = 0
        for name in ("SOI", "FQ"):
            self.register_variable(Real(name, causality=Fmi2Causality.input))
        for name in ("CA50", "IMEP"):
            self.register_variable(Real(name, causality=Fmi2Causality.output, variability=Fmi2Variability.discrete,
                                        initial=Fmi2Initial.exact))
        for name in ("fail_mode", "fail_at"):
            self.register_variable(Integer(name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed))

    def do_step(self, current_time, step_size):
        cycle = self.cycles_done + 1
        if self.fail_mode and cycle == self.fail_at:
            if self.fail_mode == 1:
                self.log(f"identity plant: deliberate discard at cycle {cycle}", Fmi2Status.error)
                return False
            raise RuntimeError(f"identity plant: deliberate exception at cycle {cycle}")
        self.CA50, self.IMEP = self.SOI, self.FQ
        self.cycles_done = cycle
        return True
