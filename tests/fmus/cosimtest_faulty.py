"""Test FMU (bundles nothing of ours) with a fault chosen by the environment, for tests/test_fuzz.py.

``COSIMTEST_FAULT`` in the host's environment when ``fmi2DoStep`` runs:
``segv`` (the host dies of SIGSEGV), ``hang`` (doStep never returns),
``nan`` (the output y becomes NaN, the call returns OK); unset: y := u.
A fault strikes at the third doStep of an instance.
"""
import os
import signal
import time

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Initial


class CosimTestFaulty(Fmi2Slave):
    description = "fault-injection test FMU: y = u until the third doStep"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u = 0.0
        self.y = 0.0
        self.steps = 0
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(Real("y", causality=Fmi2Causality.output, variability=Fmi2Variability.discrete,
                                    initial=Fmi2Initial.exact))

    def do_step(self, current_time, step_size):
        self.steps += 1
        fault = os.environ.get("COSIMTEST_FAULT", "") if self.steps >= 3 else ""
        if fault == "segv":
            os.kill(os.getpid(), signal.SIGSEGV)
        elif fault == "hang":
            while True:
                time.sleep(1.0)
        self.y = float("nan") if fault == "nan" else (self.u if abs(self.u) < 1e300 else 0.0)
        return True
