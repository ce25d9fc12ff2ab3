"""Shared fixtures: our FMUs, built once per test session into a temp folder."""
from __future__ import annotations

import pytest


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
