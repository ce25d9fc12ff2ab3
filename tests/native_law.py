"""The native controller law (fmu_controller/native/rcci_law.c) through ctypes, for the tests.

:func:`build` writes a controller's design, compiles it with the law into a shared library
(:func:`cosim.tools.native_build.law_library`) and returns a :class:`NativeLaw` over it; its ``step`` takes
what ``CycleController.step`` takes.
"""
from __future__ import annotations

import ctypes
from pathlib import Path

from cosim.tools.native_build import law_library
from fmu_controller.native_design import write_design

FIELDS = ("SOI", "FQ", "CA50_adm", "IMEP_adm", "T_soc_est", "P_soc_est")


class Output(ctypes.Structure):
    """RcciLawOutput"""

    _fields_ = [(name, ctypes.c_double) for name in FIELDS] + [("status", ctypes.c_int),
                                                                ("solve_time", ctypes.c_double)]


_DOUBLES = ctypes.POINTER(ctypes.c_double)


class NativeLaw:
    """One instance of the law of the library ``so`` (its design: the symbol ``rcci_law_design``)."""

    def __init__(self, so) -> None:
        self.library = Path(so)
        lib = ctypes.CDLL(str(so))
        lib.rcci_law_new.restype = ctypes.c_void_p
        lib.rcci_law_new.argtypes = [ctypes.c_void_p, ctypes.POINTER(ctypes.c_char_p)]
        lib.rcci_law_free.argtypes = [ctypes.c_void_p]
        lib.rcci_law_reset.argtypes = [ctypes.c_void_p]
        lib.rcci_law_initial_output.argtypes = [ctypes.c_void_p, ctypes.POINTER(Output)]
        lib.rcci_law_step.argtypes = [ctypes.c_void_p] + [ctypes.c_double] * 4 + [_DOUBLES, _DOUBLES, ctypes.c_int,
                                                                                  ctypes.POINTER(Output)]
        lib.rcci_law_cycle.restype = ctypes.c_long
        lib.rcci_law_cycle.argtypes = [ctypes.c_void_p]
        lib.rcci_law_state_size.restype = ctypes.c_size_t
        lib.rcci_law_state_size.argtypes = [ctypes.c_void_p]
        lib.rcci_law_get_state.argtypes = [ctypes.c_void_p, ctypes.c_char_p]
        lib.rcci_law_set_state.argtypes = [ctypes.c_void_p, ctypes.c_char_p]
        self._lib = lib
        design = ctypes.c_char.in_dll(lib, "rcci_law_design")
        error = ctypes.c_char_p()
        self._law = lib.rcci_law_new(ctypes.addressof(design), ctypes.byref(error))
        if not self._law:
            raise RuntimeError(f"rcci_law_new failed: {error.value.decode() if error.value else '?'}")

    def step(self, CA50, IMEP, CA50_ref, IMEP_ref, CA50_preview=(), IMEP_preview=()) -> Output:
        n = min(len(CA50_preview), len(IMEP_preview))
        pc = (ctypes.c_double * max(n, 1))(*CA50_preview[:n])
        pi = (ctypes.c_double * max(n, 1))(*IMEP_preview[:n])
        out = Output()
        self._lib.rcci_law_step(self._law, CA50, IMEP, CA50_ref, IMEP_ref, pc, pi, n, ctypes.byref(out))
        return out

    def initial_output(self) -> Output:
        out = Output()
        self._lib.rcci_law_initial_output(self._law, ctypes.byref(out))
        return out

    def get_state(self) -> bytes:
        buf = ctypes.create_string_buffer(int(self._lib.rcci_law_state_size(self._law)))
        self._lib.rcci_law_get_state(self._law, buf)
        return buf.raw

    def set_state(self, state: bytes) -> bool:
        return bool(self._lib.rcci_law_set_state(self._law, state))

    def reset(self) -> None:
        self._lib.rcci_law_reset(self._law)

    @property
    def cycle(self) -> int:
        return int(self._lib.rcci_law_cycle(self._law))

    def close(self) -> None:
        if self._law:
            self._lib.rcci_law_free(self._law)
            self._law = None

    def __del__(self):
        self.close()


def build(controller, out_dir) -> NativeLaw:
    """The native law of ``controller``'s design, compiled into ``out_dir``."""
    out = Path(out_dir)
    _, design_c = write_design(controller, out)
    return NativeLaw(law_library([design_c], out / "law.so"))
