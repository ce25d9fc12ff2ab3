"""Shared fixtures: our FMUs and the small test FMUs of tests/fmus/, built once per test session, and the
PSSC's parts on the synthetic model."""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import pytest
from hypothesis import HealthCheck, settings

from fmu_controller.controller import ControllerSettings
from fmu_controller.linear_model import synthetic_rcci_model
from fmu_controller.pssc import PSSC
from fmu_controller.sliding import SlidingDesign
from fmu_controller.terminal_set import box_rows, tracking_invariant_set

# Property-based tests (tests/test_properties.py): "ci" is the default, small and derandomized (the same
# examples on every run, so CI is reproducible and fast); HYPOTHESIS_PROFILE=thorough draws many more.
_NO_FIXTURE_CHECK = [HealthCheck.function_scoped_fixture, HealthCheck.too_slow]
settings.register_profile("ci", max_examples=25, derandomize=True, deadline=None,
                          suppress_health_check=_NO_FIXTURE_CHECK, print_blob=True)
settings.register_profile("thorough", max_examples=1000, deadline=None,
                          suppress_health_check=_NO_FIXTURE_CHECK, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

_exit_status = 0


def pytest_sessionfinish(session, exitstatus):
    global _exit_status
    _exit_status = int(exitstatus)


def pytest_unconfigure(config):
    """Leave through cosim.fmi.fmu_io.exit_process once everything is reported.

    pythonfmu 0.7's exit-time finalizer reads freed memory and sometimes aborts
    a host that loaded its FMUs, after the run is complete (see fmu_io).
    Not under mutmut (``MUTANT_UNDER_TEST`` set): it runs pytest inside its own
    process (stats, clean run) and ends each forked mutant run with ``os._exit``
    itself; the selection's FMUs are C FMUs (tests/test_master_loop.py).
    """
    from cosim.fmi import fmu_io

    if fmu_io.loaded_any and "MUTANT_UNDER_TEST" not in os.environ:
        fmu_io.exit_process(_exit_status)


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("fmu")


@pytest.fixture(scope="session")
def built(fmu_dir):
    """built(name) -> path of our FMU `name`, built on first use."""
    from cosim.tools.build import build

    cache = {}

    def get(name: str):
        if name not in cache:
            cache[name] = build([name], fmu_dir)[0]
        return cache[name]

    return get


@pytest.fixture(scope="session")
def plant_fmu(built):
    return built("RCCIEngine")


#: our native FMUs (cosim.tools.native_build), each in FMI 2.0 and 3.0
NATIVE_NAMES = ("RCCIEngine", "PSSC", "DSMC", "PSSCplus")
#: (name, FMI version) of those the session also builds with the win64 DLL, where the cross compiler is: the ones
#: the tests run under wine, and an FMI 3.0 one (the others: this platform's binary only, to keep the suite short)
NATIVE_WITH_WIN64 = (("RCCIEngine", "2"), ("PSSC", "2"), ("PSSC", "3"))


class NativeBuild(NamedTuple):
    """The session's native FMUs: ``fmus[name, FMI version]`` -> path, and ``messages``, what their builds said."""

    fmus: dict
    messages: list

    def warnings(self, name: str) -> list:
        """The compiler warnings the builds of ``name`` reported (gcc's and mingw's)."""
        return [m for m in self.messages if m.startswith(f"{name} (") and "warning" in m]


@pytest.fixture(scope="session")
def native_build(fmu_dir) -> NativeBuild:
    """Our native FMUs, built once per session from this checkout's sources into ``fmu_dir/native`` as
    ``build --native`` leaves models/fmu/native (FMI 2.0 there, 3.0 in ``fmi3/``): this platform's binary, and
    the win64 DLL too for NATIVE_WITH_WIN64."""
    from cosim.tools import native_build as nb

    if nb.compilers()["linux"] is None:
        pytest.skip("no C compiler (cc, gcc, clang or $CC) on PATH")
    fmus, messages = {}, []
    for name in NATIVE_NAMES:
        for version, path in nb.native_paths(fmu_dir / "native", name).items():
            targets = ("linux", "windows") if (name, version) in NATIVE_WITH_WIN64 else ("linux",)
            fmus[name, version] = nb.build_native(name, version, path, targets, echo=messages.append)
    return NativeBuild(fmus, messages)


@pytest.fixture(scope="session")
def native_fmu_dir(fmu_dir, native_build):
    """``fmu_dir`` (where ``built`` puts our Python FMUs) with ``native/``, the session's native FMUs: a folder as
    ``rcci-cosim build`` and ``build --native`` leave models/fmu (give it as ``--fmus``)."""
    return fmu_dir


TEST_FMU_SCRIPTS = {"identity": "cosimtest_identity_plant.py", "bar": "cosimtest_bar_plant.py",
                    "counter": "cosimtest_counter_ctrl.py"}


@pytest.fixture(scope="session")
def test_fmus(tmp_path_factory):
    """key -> path of the test FMUs (tests/fmus/, nothing of ours bundled)."""
    from pythonfmu.builder import FmuBuilder

    out = tmp_path_factory.mktemp("test_fmus")
    src = Path(__file__).parent / "fmus"
    return {key: Path(FmuBuilder.build_FMU(src / script, dest=out)) for key, script in TEST_FMU_SCRIPTS.items()}


# ------------------------------------------------------------------ controller algorithms (FMI-free)
class PSSCBase(NamedTuple):
    """The synthetic model, its sliding design (beta = -0.5 on both outputs), the terminal set of the
    controller's default boxes (lambda 0.99) and ``make(N=5, objective="qp", solver="daqp", **kw)``,
    a PSSC on them with the default weights.  The boxes and weights are absolute, as the settings'."""

    model: Any
    design: Any
    T: Any
    make: Any
    y_lo = np.array([ControllerSettings.CA50_min, ControllerSettings.IMEP_min])
    y_hi = np.array([ControllerSettings.CA50_max, ControllerSettings.IMEP_max])
    u_lo = np.array([ControllerSettings.SOI_min, ControllerSettings.FQ_min])
    u_hi = np.array([ControllerSettings.SOI_max, ControllerSettings.FQ_max])
    xi_weight = [ControllerSettings.xi_weight_CA50, ControllerSettings.xi_weight_IMEP]
    offset_weight = [ControllerSettings.offset_weight_CA50, ControllerSettings.offset_weight_IMEP]


@pytest.fixture(scope="session")
def pssc_base():
    """:class:`PSSCBase` (unpacks as model, design, T, make)."""
    model = synthetic_rcci_model()
    design = SlidingDesign(model.A, model.B, model.C, [-0.5, -0.5])
    ylo, yhi = PSSCBase.y_lo - model.y0, PSSCBase.y_hi - model.y0
    ulo, uhi = PSSCBase.u_lo - model.u0, PSSCBase.u_hi - model.u0
    Fx, fx = box_rows(ylo, yhi, model.C)
    Fu, fu = box_rows(ulo, uhi)
    T = tracking_invariant_set(design, Fx, fx, Fu, fu, lam=0.99)

    def make(N=5, objective="qp", solver="daqp", **kw):
        return PSSC(design, T, N, ulo, uhi, ylo, yhi, objective=objective, solver=solver,
                    xi_weight=PSSCBase.xi_weight, offset_weight=PSSCBase.offset_weight, **kw)
    return PSSCBase(model, design, T, make)
