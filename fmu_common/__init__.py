"""FMI adapter layer shared by our FMUs (bundled into every FMU we build).

It knows pythonfmu and the FMI 2.0 contract, never the physics or the control
law: the cycle clock (time in seconds, one engine cycle = 120/N_e s), status
and logging conventions, and a complete modelDescription.xml (units, unit
definitions, output dependencies, variabilities) written at build time.
"""
from fmu_common.slave import INPUT, OUTPUT, PARAMETER, CycleClock, CycleSlave, is_finite_number

__all__ = ["CycleSlave", "CycleClock", "is_finite_number", "INPUT", "OUTPUT", "PARAMETER"]
