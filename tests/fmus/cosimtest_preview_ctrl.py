"""Test controller FMU with three preview inputs: SOI := IMEP_ref_preview[3], FQ := CA50_ref_preview[1]
+ 1000 * preview (each doStep), so a run's CSV shows what the master wrote into the preview."""
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real
from pythonfmu.enums import Fmi2Initial

P = 3


class CosimTestPreviewController(Fmi2Slave):
    description = "preview test controller"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.CA50 = self.IMEP = self.CA50_ref = self.IMEP_ref = 0.0
        self.SOI = self.FQ = 0.0
        self.N = 2
        self.preview = 0
        self._pv = {f"{b}[{j}]": 0.0 for b in ("CA50_ref_preview", "IMEP_ref_preview") for j in range(1, P + 1)}
        for name in ("CA50", "IMEP", "CA50_ref", "IMEP_ref"):
            self.register_variable(Real(name, causality=Fmi2Causality.input))
        for name in self._pv:
            self.register_variable(Real(name, causality=Fmi2Causality.input,
                                        getter=lambda n=name: self._pv[n], setter=lambda v, n=name: self._pv.__setitem__(n, v)))
        for name in ("N", "preview"):
            self.register_variable(Integer(name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed))
        for name in ("SOI", "FQ"):
            self.register_variable(Real(name, causality=Fmi2Causality.output, variability=Fmi2Variability.discrete,
                                        initial=Fmi2Initial.exact))

    def do_step(self, current_time, step_size):
        self.SOI = self._pv["IMEP_ref_preview[3]"]
        self.FQ = self._pv["CA50_ref_preview[1]"] + 1000.0 * self.preview
        return True
