"""Units by meaning: cosim.fmi.units is the one unit check of the interface check and the master."""
from __future__ import annotations

import math

import pytest

from cfmu import Var, build_fmu, compiler
from cosim.loop import contract
from cosim.cli.main import main
from cosim.fmi.fmu_io import parse_description
from cosim.loop.scenario import Link
from cosim.fmi.units import COMMON, UnitError, conversion, link_conversion


def _var(name, unit):
    return type("V", (), {"name": name, "unit": unit, "declaredType": None})()


NO_DEFINITIONS = type("MD", (), {"unitDefinitions": []})()


@pytest.mark.parametrize("fmu_unit, contract_unit, scale, offset", [
    ("deg", "CAD", 1.0, 0.0), ("degCA", "CAD", 1.0, 0.0), ("bar", "kPa", 100.0, 0.0), ("MPa", "kPa", 1000.0, 0.0),
    ("Pa", "kPa", 1e-3, 0.0), ("g", "mg", 1000.0, 0.0), ("kg", "mg", 1e6, 0.0), ("1/min", "rpm", 1.0, 0.0),
    ("degC", "K", 1.0, 273.15), ("ms", "s", 1e-3, 0.0),
])
def test_common_units_convert_by_meaning(fmu_unit, contract_unit, scale, offset):
    c = link_conversion(NO_DEFINITIONS, _var("x", fmu_unit), contract_unit, "P")
    assert math.isclose(c.scale, scale, rel_tol=1e-12) and math.isclose(c.offset, offset, abs_tol=1e-12)
    assert c.source == ("identity" if (scale, offset) == (1.0, 0.0) else "units")
    # and back: contract value of 1 FMU unit
    assert conversion(COMMON[fmu_unit], COMMON[contract_unit]) is not None


def test_incompatible_and_unknown_units_name_the_fix():
    with pytest.raises(UnitError) as info:
        link_conversion(NO_DEFINITIONS, _var("fuel_kg", "kg"), "CAD", "CA50")
    text = str(info.value)
    assert "unit 'kg' (kg) is not compatible with 'CAD' (rad)" in text
    assert 'CA50 = { name = "fuel_kg", scale = ..., offset = ... }' in text
    with pytest.raises(UnitError, match="unit 'furlong' is unknown"):
        link_conversion(NO_DEFINITIONS, _var("x", "furlong"), "kPa", "IMEP")
    # an explicit scale/offset in the map wins, unchecked
    assert link_conversion(NO_DEFINITIONS, _var("x", "kg"), "CAD", "CA50", explicit=(2.0, 1.0)).source == "map"


def test_a_variable_without_a_unit_is_taken_in_the_contract_unit_and_says_so():
    c = link_conversion(NO_DEFINITIONS, _var("imep_bar", None), "kPa", "IMEP")
    assert (c.scale, c.offset, c.source, c.fmu_unit, c.contract_unit) == (1.0, 0.0, "assumed", None, "kPa")
    assert c.record()["by"] == "assumed"
    [line] = contract.unit_assumptions({"IMEP": c}, {"IMEP": Link("imep_bar")})
    assert "IMEP (mapped to 'imep_bar') declares no unit: taken as 'kPa'" in line
    assert 'IMEP = { name = "imep_bar", unit = "..." }' in line
    # a contract port without a unit (a weight, say) assumes nothing
    assert link_conversion(NO_DEFINITIONS, _var("w", None), None, "beta_CA50").source == "identity"


def test_a_unit_declared_in_the_map_converts_by_meaning_and_scale_still_wins():
    c = link_conversion(NO_DEFINITIONS, _var("imep_bar", None), "kPa", "IMEP", map_unit="bar")
    assert (c.scale, c.offset, c.source, c.fmu_unit) == (100.0, 0.0, "units", "bar")
    c = link_conversion(NO_DEFINITIONS, _var("t", None), "K", "T_in", map_unit="degC")
    assert (c.scale, c.offset) == (1.0, 273.15)
    explicit = link_conversion(NO_DEFINITIONS, _var("imep_bar", None), "kPa", "IMEP", explicit=(99.0, 0.0),
                               map_unit="bar")
    assert (explicit.scale, explicit.source) == (99.0, "map")
    with pytest.raises(UnitError, match="is not compatible with 'kPa'"):
        link_conversion(NO_DEFINITIONS, _var("imep_bar", None), "kPa", "IMEP", map_unit="mg")
    with pytest.raises(UnitError, match="the map declares unit 'bar' for 'p', the FMU declares 'kPa'"):
        link_conversion(NO_DEFINITIONS, _var("p", "kPa"), "kPa", "IMEP", map_unit="bar")


pytestmark_cc = pytest.mark.skipif(compiler() is None, reason="no C compiler")


@pytestmark_cc
def test_unit_definitions_base_unit_is_read(tmp_path):
    """A unit the FMU defines with a BaseUnit (psi, not in the table) converts by its factor."""
    variables = [Var("SOI", "input", start=40.0, unit="deg"), Var("FQ", "input", start=18.0, unit="mg"),
                 Var("CA50", "output", start=6.0, unit="deg"), Var("IMEP", "output", start=87.0, unit="psi")]
    fmu = build_fmu(tmp_path, "PsiEngine", variables, units={"psi": {"kg": 1, "m": -1, "s": -2, "factor": 6894.757},
                                                            "deg": {"rad": 1, "factor": math.pi / 180}, "mg": None})
    md = parse_description(fmu)
    assert contract.interface_problems(md, "plant", h=0.12) == []
    conv = contract.conversions(md, "plant")
    assert math.isclose(conv["IMEP"].scale, 6.894757) and conv["CA50"].source == "identity"


@pytestmark_cc
def test_validate_kg_against_cad_fails_and_names_the_fix(tmp_path, capsys):
    variables = [Var("SOI", "input", start=40.0, unit="deg"), Var("FQ", "input", start=18.0, unit="mg"),
                 Var("ca50", "output", start=6.0, unit="kg"), Var("IMEP", "output", start=6.0, unit="bar")]
    fmu = build_fmu(tmp_path, "KgEngine", variables)
    cmap = tmp_path / "map.toml"
    cmap.write_text('[plant]\nCA50 = "ca50"\n')
    assert main(["validate", str(fmu), "--map", str(cmap), "--contract", "plant"]) == 1
    out = capsys.readouterr().out
    assert "CA50 (mapped to 'ca50'): unit 'kg' (kg) is not compatible with 'CAD'" in out
    assert 'write the conversion into the map, CA50 = { name = "ca50", scale = ..., offset = ... }' in out
    # bar converts (a note, no problem); with the map's own scale the kg output is accepted
    assert "IMEP [kPa] = 100 * FMU [bar]" not in out  # conversions are listed only for a passing FMU
    cmap.write_text('[plant]\nCA50 = { name = "ca50", scale = 1.0 }\n')
    assert main(["validate", str(fmu), "--map", str(cmap), "--contract", "plant"]) == 0
    out = capsys.readouterr().out
    assert "unit conversion: IMEP [kPa] = 100 * FMU [bar] (by unit meaning)" in out
    assert "unit conversion: CA50 [CAD] = 1 * FMU [kg] (from the map)" in out
    assert Link("x", 1.0, explicit=True).identity
