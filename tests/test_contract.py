"""The interface contracts (cosim/loop/contract.py) port by port, on model descriptions alone (no FMU built or run).

The contracts are written out here once more as the docs' FMU variables
reference states them (name, causality, type, unit): a candidate that has exactly these
ports fulfils the contract, in FMI 2.0 and 3.0; breaking any one port (its
causality, variability, type or unit, or removing it) is reported for that
port, and only the required ports may not be missing. The candidates are
modelDescription.xml files written by :func:`_xml` and read by fmpy.
"""
from __future__ import annotations

import zipfile
from contextlib import contextmanager
from types import SimpleNamespace
from typing import Optional

import fmpy
import pytest

from cosim.loop import contract
from cosim.fmi.fmu_io import FMUError
from cosim.loop.scenario import Link
from cosim.fmi.units import Conversion

# (name, causality, type, unit): the engine's and the controllers' interfaces as documented
PLANT = [
    ("SOI", "input", "Real", "CAD"), ("FQ", "input", "Real", "mg"),
    ("CA50", "output", "Real", "CAD"), ("IMEP", "output", "Real", "kPa"), ("T_soc", "output", "Real", "K"),
    ("P_soc", "output", "Real", "kPa"), ("SOC", "output", "Real", "CAD"), ("misfire", "output", "Boolean", None),
    ("cycle", "output", "Integer", None),
    ("PR", "parameter", "Real", "%"), ("T_in", "parameter", "Real", "K"), ("P_in", "parameter", "Real", "kPa"),
    ("N_e", "parameter", "Real", "rpm"), ("cv_CA50", "parameter", "Real", "CAD"),
    ("cv_IMEP", "parameter", "Real", "kPa"), ("noise_CA50", "parameter", "Real", "CAD"),
    ("noise_IMEP", "parameter", "Real", "kPa"), ("seed", "parameter", "Integer", None),
]
_BOTH = (("CA50", "CAD"), ("IMEP", "kPa"))
CONTROLLER = (
    [(y, "input", "Real", u) for y, u in _BOTH] + [(f"{y}_ref", "input", "Real", u) for y, u in _BOTH]
    + [("SOI", "output", "Real", "CAD"), ("FQ", "output", "Real", "mg")]
    + [(f"{y}_adm", "output", "Real", u) for y, u in _BOTH]
    + [("T_soc_est", "output", "Real", "K"), ("P_soc_est", "output", "Real", "kPa"),
       ("status", "output", "Integer", None), ("solve_time", "output", "Real", "s")]
    + [("N", "parameter", "Integer", None), ("beta_CA50", "parameter", "Real", None),
       ("beta_IMEP", "parameter", "Real", None)]
    + [(f"{x}_{end}", "parameter", "Real", u) for x, u in (("SOI", "CAD"), ("FQ", "mg")) + _BOTH
       for end in ("min", "max")]
    + [("lambda", "parameter", "Real", None), ("objective", "parameter", "String", None),
       ("solver", "parameter", "String", None), ("offset_free", "parameter", "Boolean", None),
       ("N_e", "parameter", "Real", "rpm"), ("delay_cycles", "parameter", "Integer", None),
       ("preview", "parameter", "Integer", None)]
    + [(f"{w}_weight_{y}", "parameter", "Real", None) for w in ("xi", "offset", "track") for y, _ in _BOTH]
    + [(f"{s}_std_{y}", "parameter", "Real", u) for s in ("process", "meas", "dist") for y, u in _BOTH]
    + [("move_weight_SOI", "parameter", "Real", None), ("move_weight_FQ", "parameter", "Real", None)]
    + [(f"{y}_ref_preview[{j}]", "input", "Real", u) for y, u in _BOTH for j in range(1, 11)]
    + [("steady_map", "parameter", "Boolean", None)]
)
SPEC = {"plant": PLANT, "controller": CONTROLLER}
REQUIRED = {"plant": {"SOI", "FQ", "CA50", "IMEP"},
            "controller": {"CA50", "IMEP", "CA50_ref", "IMEP_ref", "SOI", "FQ"}}
FMI3_TYPE = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean", "String": "String"}
START = {"Real": "1.0", "Integer": "1", "Boolean": "false", "String": "qp"}
#: a unit of another dimension than each contract unit
OTHER_UNIT = {"CAD": "kg", "mg": "K", "kPa": "s", "K": "mg", "%": "kPa", "rpm": "bar", "s": "rpm"}


def _xml(ports, version: str = "2.0", variable_step: bool = True, step: Optional[str] = "0.12",
         units: str = "") -> str:
    """A co-simulation modelDescription.xml with ``ports`` [(name, causality, type, unit)] (``units``: the
    UnitDefinitions element, none by default; ``step`` None: no DefaultExperiment, "": one without a step size)."""
    fmi2 = version == "2.0"
    flag = f'canHandleVariableCommunicationStepSize="{str(variable_step).lower()}"'
    lines = [f'<fmiModelDescription fmiVersion="{version}" modelName="Candidate" '
             + ('guid="{0}">' if fmi2 else 'instantiationToken="{0}">'),
             f'<CoSimulation modelIdentifier="Candidate" {flag}/>', units,
             "" if step is None else f'<DefaultExperiment startTime="0"{f" stepSize={step!r}" if step else ""}/>',
             "<ModelVariables>"]
    for vr, (name, causality, kind, unit) in enumerate(ports, start=1):
        variability = "fixed" if causality == "parameter" else "continuous" if kind == "Real" else "discrete"
        attrs = f'name="{name}" valueReference="{vr}" causality="{causality}" variability="{variability}"' \
            + (' initial="exact"' if causality == "output" else "")
        value = f'start="{START[kind]}"' + (f' unit="{unit}"' if unit else "")
        lines.append(f'<ScalarVariable {attrs}><{kind} {value}/></ScalarVariable>' if fmi2
                     else f'<{FMI3_TYPE[kind]} {attrs} {value}/>')
    outputs = [vr for vr, port in enumerate(ports, start=1) if port[1] == "output"]
    structure = ("<Outputs>" + "".join(f'<Unknown index="{i}"/>' for i in outputs) + "</Outputs>" if fmi2
                 else "".join(f'<Output valueReference="{vr}"/>' for vr in outputs))
    lines += ["</ModelVariables>", f"<ModelStructure>{structure}</ModelStructure>", "</fmiModelDescription>"]
    return "\n".join(lines)


def _md(tmp_path, ports, name: str = "modelDescription.xml", **kwargs):
    path = tmp_path / name
    path.write_text(_xml(ports, **kwargs))
    return fmpy.read_model_description(str(path), validate=False)


def _fmu(tmp_path, ports, binary: bool = True, **kwargs):
    """An FMU file with this model description (the binary a stand-in: the check never loads it)."""
    from cosim.fmi.fmu_io import this_platform

    md = _md(tmp_path, ports, **kwargs)
    path = tmp_path / "Candidate.fmu"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("modelDescription.xml", _xml(ports, **kwargs))
        if binary:
            z.writestr(f"binaries/{this_platform(md)}/Candidate{fmpy.sharedLibraryExtension}", b"stand-in")
    return path


@pytest.fixture(scope="module")
def mds(tmp_path_factory):
    """role -> FMI 2.0 model description with exactly the contract's ports."""
    tmp = tmp_path_factory.mktemp("md")
    return {role: _md(tmp, ports, f"{role}.xml") for role, ports in SPEC.items()}


@contextmanager
def _changed(md, variable: Optional[str] = None, **attrs):
    """``md`` with its own attributes, or those of its ``variable``, changed (restored afterwards)."""
    obj = md if variable is None else next(v for v in md.modelVariables if v.name == variable)
    old = {k: getattr(obj, k) for k in attrs}
    for k, value in attrs.items():
        setattr(obj, k, value)
    try:
        yield md
    finally:
        for k, value in old.items():
            setattr(obj, k, value)


@contextmanager
def _without(md, name: str):
    keep = list(md.modelVariables)
    md.modelVariables[:] = [v for v in keep if v.name != name]
    try:
        yield md
    finally:
        md.modelVariables[:] = keep


def test_a_port_is_a_real_without_a_unit_unless_given():
    assert contract.Port("x", "output") == contract.Port("x", "output", "Real", None)
    assert contract.Port("misfire", "output", "Boolean").unit is None
    assert [p for p in contract.CONTRACTS["plant"] if p.name == "misfire"] == [
        contract.Port("misfire", "output", "Boolean", None)]


def test_the_contracts_are_the_readme_tables():
    for role, ports in SPEC.items():
        assert [(p.name, p.causality, p.type, p.unit) for p in contract.CONTRACTS[role]] == ports
    assert {role: set(names) for role, names in contract.REQUIRED.items()} == REQUIRED


@pytest.mark.parametrize("version", ["2.0", "3.0"])
def test_exactly_the_contract_ports_fulfil_it(tmp_path, version):
    for role, ports in SPEC.items():
        assert contract.interface_problems(_md(tmp_path, ports, version=version), role, h=0.12) == []
        assert contract.interface_problems(_md(tmp_path, ports, version=version), role) == []


@pytest.mark.parametrize("role", ["plant", "controller"])
def test_each_port_is_checked_for_causality_variability_type_and_unit(mds, role):
    md = mds[role]
    for name, causality, kind, unit in SPEC[role]:
        other = {"input": "output", "output": "input", "parameter": "input"}[causality]
        with _changed(md, name, causality=other):
            assert contract.interface_problems(md, role) == [
                f"{name}: causality {other!r}, expected {causality!r}"], name
        bad, allowed = ("constant", "'continuous' or 'discrete'") if causality != "parameter" else \
            ("continuous", "'fixed' or 'tunable'")
        with _changed(md, name, variability=bad):
            assert contract.interface_problems(md, role) == [
                f"{name}: variability {bad!r}, expected {allowed} for an {causality}"], name
        wrong = "Integer" if kind == "Real" else "Real"
        with _changed(md, name, type=wrong, unit=None):
            assert contract.interface_problems(md, role) == [f"{name}: type {wrong}, expected {kind}"], name
        if unit is not None:
            with _changed(md, name, unit=OTHER_UNIT[unit]):
                problems = contract.interface_problems(md, role)
            assert len(problems) == 1 and problems[0].startswith(
                f"{name}: unit {OTHER_UNIT[unit]!r} ") and f"not compatible with {unit!r}" in problems[0], problems
            with _changed(md, name, unit="no_such_unit"):
                problems = contract.interface_problems(md, role)
            assert len(problems) == 1 and problems[0].startswith(f"{name}: unit 'no_such_unit' is unknown"), problems


@pytest.mark.parametrize("role", ["plant", "controller"])
def test_only_the_required_ports_may_not_be_missing(mds, role):
    md = mds[role]
    names = sorted(v.name for v in md.modelVariables)
    for name, causality, kind, unit in SPEC[role]:
        with _without(md, name):
            problems = contract.interface_problems(md, role)
            if name in REQUIRED[role]:
                rest = ", ".join(n for n in names if n != name)
                assert problems == [f"missing {causality} {name} ({kind}{', ' + unit if unit else ''})",
                                    f"its variables: {rest} (use a connection map, --map)"], name
            else:
                assert problems == [], name
            # an optional port the map names is missing if the FMU lacks the mapped name
            mapped = contract.interface_problems(md, role, {name: Link("no_such")})
            assert mapped[0] == (f"missing {causality} {name} (mapped to 'no_such') "
                                 f"({kind}{', ' + unit if unit else ''})"), mapped
            assert mapped[-1].startswith("its variables: ") and len(mapped) == 2


def test_variability_defaults_by_type_when_not_declared(mds):
    """FMI 2.0's default variability is continuous: fine for a Real output, not for an Integer one or a parameter."""
    md = mds["plant"]
    with _changed(md, "CA50", variability=None):
        assert contract.interface_problems(md, "plant") == []
    with _changed(md, "PR", variability=None):
        assert contract.interface_problems(md, "plant") == [
            "PR: variability 'continuous', expected 'fixed' or 'tunable' for an parameter"]
    with _changed(md, "seed", variability=None):  # an Integer's default is discrete
        assert contract.interface_problems(md, "plant") == [
            "seed: variability 'discrete', expected 'fixed' or 'tunable' for an parameter"]
    with _changed(md, "PR", variability="tunable"):
        assert contract.interface_problems(md, "plant") == []
    with _changed(md, "cycle", variability="continuous"), _changed(md, "CA50", variability="discrete"):
        assert contract.interface_problems(md, "plant") == []


def test_a_wrong_causality_is_not_also_a_variability_problem(mds):
    md = mds["plant"]
    with _changed(md, "SOI", causality="parameter", variability="continuous"):
        assert contract.interface_problems(md, "plant") == ["SOI: causality 'parameter', expected 'input'"]


def test_units_through_the_map(mds):
    """A compatible unit is no problem; an explicit scale or offset in the map skips the unit check and asks Real."""
    md = mds["plant"]
    with _changed(md, "IMEP", unit="bar"), _changed(md, "T_in", unit="degC"):
        assert contract.interface_problems(md, "plant") == []
        conv = contract.conversions(md, "plant")
    assert conv["IMEP"] == Conversion(100.0, 0.0, "units", "bar", "kPa")
    assert conv["T_in"] == Conversion(1.0, 273.15, "units", "degC", "K")
    assert conv["CA50"] == Conversion(1.0, 0.0, "identity", "CAD", "CAD")
    assert set(conv) == {n for n, _, kind, _ in PLANT if kind == "Real"}  # every Real port, no Boolean/Integer
    with _changed(md, "IMEP", unit="kg"):
        assert contract.interface_problems(md, "plant", {"IMEP": Link("IMEP", 2.0)}) == []
        assert contract.interface_problems(md, "plant", {"IMEP": Link("IMEP", 1.0, 5.0)}) == []
        assert contract.interface_problems(md, "plant", {"IMEP": Link("IMEP", 1.0, 0.0, explicit=True)}) == []
        assert contract.interface_problems(md, "plant", {"IMEP": Link("IMEP")})[0].startswith("IMEP: unit 'kg'")
        assert contract.conversions(md, "plant", {"IMEP": Link("IMEP", 2.0, 1.0)})["IMEP"] == \
            Conversion(2.0, 1.0, "map", "kg", "kPa")
    # a scaled Integer port must be Real in the FMU (the map converts a number)
    with _changed(md, "cycle", type="Real"):
        assert contract.interface_problems(md, "plant", {"cycle": Link("cycle", 2.0)}) == []
        assert contract.interface_problems(md, "plant", {"cycle": Link("cycle", 1.0, 0.0, explicit=True)}) == []
    assert contract.interface_problems(md, "plant", {"cycle": Link("cycle", 2.0)}) == [
        "cycle: type Integer, expected Real"]


def test_units_the_fmu_defines(tmp_path):
    """A unit in the FMU's UnitDefinitions (with a BaseUnit) is read from there, not guessed from its name."""
    units = '<UnitDefinitions><Unit name="hbar"><BaseUnit kg="1" m="-1" s="-2" factor="1e7"/></Unit></UnitDefinitions>'
    ports = [p if p[0] not in ("IMEP", "CA50") else (p[0], "output", "Real", "hbar") for p in PLANT]
    md = _md(tmp_path, ports, units=units)
    with _changed(md, "CA50", unit="CAD"):
        assert contract.conversions(md, "plant")["IMEP"] == Conversion(10000.0, 0.0, "units", "hbar", "kPa")
    assert contract.interface_problems(md, "plant") == [
        "CA50: unit 'hbar' (kg m^-1 s^-2) is not compatible with 'CAD' (rad): map a variable in a CAD-compatible "
        "unit, or write the conversion into the map, CA50 = { name = \"CA50\", scale = ..., offset = ... } with "
        "CA50 [CAD] = scale * CA50 [hbar] + offset"]


def test_an_unknown_unit_says_what_to_write_into_the_map(mds):
    md = mds["plant"]
    with _changed(md, "FQ", name="fuel_x", unit="mg_per_stroke"):
        problems = contract.interface_problems(md, "plant", {"FQ": Link("fuel_x")})
    assert problems == [
        "FQ (mapped to 'fuel_x'): unit 'mg_per_stroke' is unknown (not in the FMU's UnitDefinitions with a BaseUnit, "
        "not a common unit), expected 'mg': write the conversion into the map, FQ = { name = \"fuel_x\", scale = ..., "
        "offset = ... } with FQ [mg] = scale * fuel_x [mg_per_stroke] + offset"]


def test_renamed_ports_through_the_map(tmp_path):
    renamed = [("soi_deg", "input", "Real", "deg"), ("fuel", "input", "Real", "mg"),
               ("ca50", "output", "Real", "deg"), ("imep_bar", "output", "Real", "bar"),
               ("speed", "parameter", "Real", "1/min")]
    md = _md(tmp_path, renamed)
    links = {"SOI": Link("soi_deg"), "FQ": Link("fuel"), "CA50": Link("ca50"), "IMEP": Link("imep_bar"),
             "N_e": Link("speed")}
    assert contract.interface_problems(md, "plant", links, h=0.08) == []
    conv = contract.conversions(md, "plant", links)
    assert set(conv) == {"SOI", "FQ", "CA50", "IMEP", "N_e"} and conv["IMEP"].scale == 100.0
    assert conv["SOI"] == Conversion(1.0, 0.0, "identity", "deg", "CAD")
    problems = contract.interface_problems(md, "plant", {"SOI": Link("soi_deg")})
    assert problems == ["missing input FQ (Real, mg)", "missing output CA50 (Real, CAD)",
                        "missing output IMEP (Real, kPa)",
                        "its variables: ca50, fuel, imep_bar, soi_deg, speed (use a connection map, --map)"]
    bad = contract.interface_problems(md, "plant", {**links, "IMEP": Link("speed")})
    assert bad[0] == "IMEP (mapped to 'speed'): causality 'parameter', expected 'output'"
    assert bad[1].startswith("IMEP (mapped to 'speed'): unit '1/min' (s^-1) is not compatible with 'kPa'") \
        and len(bad) == 2


def test_explicit_conversion():
    assert contract.explicit_conversion(None) is None
    assert contract.explicit_conversion(Link("x")) is None
    assert contract.explicit_conversion(Link("x", 2.0)) == (2.0, 0.0)
    assert contract.explicit_conversion(Link("x", 1.0, -3.0)) == (1.0, -3.0)
    assert contract.explicit_conversion(Link("x", 1.0, 0.0, explicit=True)) == (1.0, 0.0)
    assert contract.explicit_conversion(Link("x", 2.0, 1.0, explicit=False)) is None
    # any object with a name (and maybe scale/offset), as the map's links
    assert contract.explicit_conversion(SimpleNamespace(name="x")) is None
    assert contract.explicit_conversion(SimpleNamespace(name="x", scale=3)) == (3.0, 0.0)
    assert contract.explicit_conversion(SimpleNamespace(name="x", offset=2)) == (1.0, 2.0)
    assert type(contract.explicit_conversion(SimpleNamespace(name="x", scale=3, offset=1))[0]) is float


def test_fmi_version_and_co_simulation_come_first(mds, tmp_path):
    md = mds["plant"]
    with _changed(md, "SOI", causality="output"):
        with _changed(md, fmiVersion="1.0"):
            assert contract.interface_problems(md, "plant") == ["FMI version 1.0, expected 2.0 or 3.0"]
        with _changed(md, coSimulation=None):
            assert contract.interface_problems(md, "plant") == [
                "no co-simulation interface (model exchange only); co-simulation is required"]
        with _changed(md, fmiVersion="4.0", coSimulation=None):
            assert len(contract.interface_problems(md, "plant")) == 2
    assert contract.interface_problems(_md(tmp_path, PLANT, version="3.0"), "plant") == []


def test_fixed_step_capability(tmp_path):
    """Without a variable communication step size, the fixed step must be one engine cycle (1e-9 relative)."""
    def problems(step, h):
        return contract.interface_problems(_md(tmp_path, PLANT, variable_step=False, step=step), "plant", h=h)

    assert problems("0.12", 0.12) == [] and problems("0.12", None) == []
    assert problems(repr(0.12 * (1 + 5e-10)), 0.12) == [] and problems(repr(0.12 * (1 - 5e-10)), 0.12) == []
    assert problems(repr(0.12 * (1 + 2e-9)), 0.12) != [] and problems(repr(0.12 * (1 - 2e-9)), 0.12) != []
    assert problems("0.1", 0.12) == ["cannot handle a variable communication step size and its fixed step is "
                                     "0.1 s; the master steps one engine cycle (0.12 s)"]
    assert problems("", 0.08) == ["cannot handle a variable communication step size and declares no fixed step; "
                                  "the master steps one engine cycle (0.08 s)"]
    assert problems(None, None) == ["cannot handle a variable communication step size and declares no fixed step; "
                                    "the master steps one engine cycle"]
    assert problems(None, 0.12) == ["cannot handle a variable communication step size and declares no fixed step; "
                                    "the master steps one engine cycle (0.12 s)"]
    # the tolerance is inclusive: this step is exactly 1e-9 h from h (in floating point)
    h = 0.02000000165480742
    assert abs(0.02000000167480742 - h) == contract.STEP_RTOL * h
    assert problems("0.02000000167480742", h) == [] and problems("0.02000000167480743", h) != []
    # a variable step size needs no fixed step
    assert contract.interface_problems(_md(tmp_path, PLANT, step=None), "plant", h=0.08) == []
    assert contract.interface_problems(_md(tmp_path, PLANT, step="0.5"), "plant", h=0.08) == []


def test_guess_contract(mds, tmp_path):
    assert contract.guess_contract(mds["plant"]) == "plant"
    assert contract.guess_contract(mds["controller"]) == "controller"
    assert contract.guess_contract(_md(tmp_path, [("y", "output", "Real", None)])) == "plant"  # a tie
    # only inputs count: a plant with one input still resembles a plant, not its outputs' controller
    one_input = [p for p in PLANT if p[0] != "FQ"]
    assert contract.guess_contract(_md(tmp_path, one_input)) == "plant"
    # through the map
    renamed = _md(tmp_path, [("u1", "input", "Real", None), ("u2", "input", "Real", None),
                             ("CA50", "input", "Real", None)])
    assert contract.guess_contract(renamed) == "controller"
    assert contract.guess_contract(renamed, {"plant": {"SOI": Link("u1"), "FQ": Link("u2")}}) == "plant"
    assert contract.guess_contract(renamed, {"controller": {"SOI": Link("u1"), "FQ": Link("u2")}}) == "controller"


def test_require_interface(tmp_path):
    bad = [p for p in PLANT if p[0] != "CA50"]
    with pytest.raises(contract.InterfaceError) as info:
        contract.require_interface(_fmu(tmp_path, bad), "plant", h=0.12)
    err = info.value
    assert err.role == "plant" and err.path == tmp_path / "Candidate.fmu" and len(err.problems) == 2
    assert str(err) == (f"plant FMU {tmp_path / 'Candidate.fmu'} does not fulfil the plant interface contract "
                        "(2 mismatch(es)):\n  - missing output CA50 (Real, CAD)\n  - its variables: "
                        + ", ".join(sorted(p[0] for p in bad)) + " (use a connection map, --map)")
    assert isinstance(err, ValueError)
    assert contract.require_interface(_fmu(tmp_path, PLANT), "plant", h=0.12) is None
    # the engine cycle reaches the step-size check
    fixed = _fmu(tmp_path, PLANT, variable_step=False, step="0.12")
    assert contract.require_interface(fixed, "plant", h=0.12) is None
    with pytest.raises(contract.InterfaceError, match=r"fixed step is 0.12 s; the master steps one engine cycle "
                                                       r"\(0.08 s\)"):
        contract.require_interface(fixed, "plant", h=0.08)
    # a candidate that fulfils the contract but has no binary for this machine: one line, no mismatch list
    with pytest.raises(FMUError, match=r"no binary for this platform .*it has binaries for: none"):
        contract.require_interface(_fmu(tmp_path, PLANT, binary=False), "plant", h=0.12)
    # the mismatches come first: no platform check of a candidate that does not fulfil its contract
    with pytest.raises(contract.InterfaceError, match=r"\(2 mismatch\(es\)\):\n  - missing output T_soc \(mapped to 'x'\)"):
        contract.require_interface(_fmu(tmp_path, PLANT, binary=False), "plant", {"T_soc": Link("x")}, h=0.12)


def test_check_fmu_reports_fmpy_the_contract_and_each_unit_conversion(tmp_path):
    """validate's report of one FMU file: the contract guessed from its ports, fmpy's "unit not defined" for
    a unit read by meaning as a note, a conversion by meaning per port, and a mismatch as a problem."""
    ports = [(n, c, t, {"CAD": "deg", "kPa": "bar"}.get(u, u)) for n, c, t, u in PLANT]
    check = contract.check_fmu(_fmu(tmp_path, ports))
    assert check.contract == "plant" and check.ok, check.problems
    assert "unit conversion: IMEP [kPa] = 100 * FMU [bar] (by unit meaning)" in check.notes
    assert any(n.startswith("note: fmpy: ") and "'deg'" in n for n in check.notes), check.notes
    bad = [(n, c, t, "s" if n == "FQ" else u) for n, c, t, u in PLANT]
    check = contract.check_fmu(_fmu(tmp_path, bad), "plant")
    assert not check.ok and [p for p in check.problems if p.startswith("plant contract: FQ: ")], check.problems
    assert not [n for n in check.notes if n.startswith("unit conversion:")]   # no conversions of a failed check


def test_check_fmu_warns_of_an_unknown_map_key_and_a_mapped_variable_without_a_unit(tmp_path):
    renamed = [("ca50" if n == "CA50" else n, c, t, None if n == "CA50" else u) for n, c, t, u in PLANT]
    cmap = {"plant": {"CA50": Link("ca50"), "CA5O": Link("x")}}
    check = contract.check_fmu(_fmu(tmp_path, renamed), "auto", cmap)
    assert check.ok, check.problems
    warnings = [n for n in check.notes if n.startswith("warning: plant contract: ")]
    assert any("map key 'CA5O' is not a plant contract name" in w for w in warnings), warnings
    assert any("CA50 (mapped to 'ca50') declares no unit: taken as 'CAD'" in w for w in warnings), warnings
