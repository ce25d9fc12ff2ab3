"""Which of our FMUs the tools pick: the native one where it builds, the pythonfmu one where it does not."""
from __future__ import annotations

from pathlib import Path

import pytest

from cosim.tools import build


@pytest.fixture
def no_native(monkeypatch):
    """A machine where every native build fails, and whose pythonfmu FMUs are already in ``fmus``."""
    def fail(*_args, **_kwargs):
        raise RuntimeError("no C compiler")

    monkeypatch.setattr(build, "native_controller", fail)
    monkeypatch.setattr(build, "_native_fmu", fail)
    monkeypatch.setattr(build, "ensure_fmus", lambda names, fmus, echo=print: [Path(fmus) / f"{n}.fmu" for n in names])
    monkeypatch.delenv(build.FMUS_ENV, raising=False)
    monkeypatch.setattr(build, "fmu_kind", lambda: "native")


def test_a_failed_native_controller_build_falls_back_to_the_pythonfmu_one_and_says_so(no_native, tmp_path):
    said = []
    chosen = build.controller_for("PSSC+", fmus=tmp_path, echo=said.append)
    assert chosen == build.ControllerFMU(tmp_path / "PSSCplus.fmu")
    assert said == ["the native PSSCplus could not be built (no C compiler); using the pythonfmu one"]


def test_a_failed_native_engine_build_falls_back_to_the_pythonfmu_one_and_says_so(no_native, tmp_path):
    said = []
    assert build.plant_fmu(fmus=tmp_path, echo=said.append) == tmp_path / "RCCIEngine.fmu"
    assert said and "native RCCIEngine could not be built" in said[0]


def test_asking_for_native_fmus_raises_the_build_failure_instead_of_falling_back(no_native, tmp_path, monkeypatch):
    monkeypatch.setenv(build.FMUS_ENV, "native")
    with pytest.raises(RuntimeError, match="no C compiler"):
        build.controller_for("DSMC", fmus=tmp_path, echo=lambda _line: None)
    with pytest.raises(RuntimeError, match="no C compiler"):
        build.plant_fmu(fmus=tmp_path, echo=lambda _line: None)


def test_an_unknown_fmu_kind_is_refused_naming_the_choices(monkeypatch):
    monkeypatch.setenv(build.FMUS_ENV, "cython")
    with pytest.raises(ValueError, match="must be 'native' or 'python'"):
        build.fmu_kind()
