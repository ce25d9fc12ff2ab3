"""Shared fixtures: our FMUs, built once per test session into a temp folder."""
from __future__ import annotations

import pytest

_exit_status = 0


def pytest_sessionfinish(session, exitstatus):
    global _exit_status
    _exit_status = int(exitstatus)


def pytest_unconfigure(config):
    """Leave through cosim.fmu_io.exit_process once everything is reported.

    pythonfmu 0.7's exit-time finalizer reads freed memory and sometimes aborts
    a host that loaded its FMUs, after the run is complete (see fmu_io).
    """
    from cosim import fmu_io

    if fmu_io.loaded_any:
        fmu_io.exit_process(_exit_status)


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("fmu")


@pytest.fixture(scope="session")
def built(fmu_dir):
    """built(name) -> path of our FMU `name`, built on first use."""
    from cosim.build import build

    cache = {}

    def get(name: str):
        if name not in cache:
            cache[name] = build([name], fmu_dir)[0]
        return cache[name]

    return get


@pytest.fixture(scope="session")
def plant_fmu(built):
    return built("RCCIEngine")
