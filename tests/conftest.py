"""Shared fixtures: our FMUs and the small test FMUs of tests/fmus/, built once per test session."""
from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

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


TEST_FMU_SCRIPTS = {"identity": "cosimtest_identity_plant.py", "bar": "cosimtest_bar_plant.py",
                    "counter": "cosimtest_counter_ctrl.py"}


@pytest.fixture(scope="session")
def test_fmus(tmp_path_factory):
    """key -> path of the test FMUs (tests/fmus/, nothing of ours bundled)."""
    from pythonfmu.builder import FmuBuilder

    out = tmp_path_factory.mktemp("test_fmus")
    src = Path(__file__).parent / "fmus"
    return {key: Path(FmuBuilder.build_FMU(src / script, dest=out)) for key, script in TEST_FMU_SCRIPTS.items()}
