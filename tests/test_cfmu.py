"""The test-FMU builder (tests/cfmu.py): one C model, built as FMI 2.0 and 3.0, gives the same
trajectory through fmpy and passes fmpy's validation; a stand-in platform ships no loadable binary."""
from __future__ import annotations

import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.validation import validate_fmu

from cfmu import Var, build_fmu, compiler

pytestmark = pytest.mark.skipif(compiler() is None, reason="no C compiler")

VARIABLES = [Var("k", "parameter", start=2.0), Var("u", "input", start=1.0, unit="bar"),
             Var("y", "output", start=2.0, unit="bar"), Var("n", "output", type="Integer")]
BAR = {"bar": {"kg": 1, "m": -1, "s": -2, "factor": 1e5}}
# y(k) = k u + (cycles done before), n counts the steps; slot 4 is internal state
STEP = "v[2] = v[0] * v[1] + v[4]; v[4] += 1; v[3] += 1; return 0;"


@pytest.mark.parametrize("version", ["2.0", "3.0"])
def test_one_model_in_both_fmi_versions(tmp_path, version):
    fmu = build_fmu(tmp_path, "Gain", VARIABLES, init="v[2] = v[0] * v[1];", step=STEP, fmi_version=version,
                    extra_slots=1, units=BAR)
    assert validate_fmu(str(fmu)) == []
    assert read_model_description(str(fmu)).fmiVersion == version
    result = simulate_fmu(str(fmu), stop_time=0.36, output_interval=0.12, start_values={"k": 3.0})
    assert list(result["y"]) == [3.0, 3.0, 4.0, 5.0]
    assert list(result["n"]) == [0, 1, 2, 3]


def test_other_platform_and_sources(tmp_path):
    fmu = build_fmu(tmp_path, "WinOnly", VARIABLES, binaries=("win64",), sources=True)
    import zipfile

    names = zipfile.ZipFile(fmu).namelist()
    assert "binaries/win64/WinOnly.dll" in names and "sources/WinOnly.c" in names
    assert not any(n.startswith("binaries/linux") for n in names)
