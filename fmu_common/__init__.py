"""FMI adapter layer shared by our FMUs (bundled into every FMU we build).

It knows pythonfmu and the FMI 2.0 contract, never the physics or the control
law: the cycle clock (time in seconds, one engine cycle = 120/N_e s), status
and logging conventions, and a complete modelDescription.xml (units, unit
definitions, output dependencies, variabilities) written at build time.
The variable tables (:mod:`fmu_common.variables`) serve the pythonfmu FMUs and
the native ones: ``native/`` is the C layer of our native FMUs (FMI 2.0 and
3.0 over one model interface), :mod:`fmu_common.native_description` writes
their model descriptions and C tables.
"""
from fmu_common.slave import INPUT, OUTPUT, PARAMETER, CycleClock, CycleSlave, is_finite_number

__all__ = ["CycleSlave", "CycleClock", "is_finite_number", "INPUT", "OUTPUT", "PARAMETER"]
