"""FMUInstance's per-cycle readers and writers give and take values in the order of the names asked for,
whatever the order of their types, with each type's Python type, in FMI 2.0 and 3.0."""
from __future__ import annotations

import pytest

from cfmu import Var, build_fmu, compiler
from cosim.fmi.fmu_io import FMUError, FMUInstance

pytestmark = pytest.mark.skipif(compiler() is None, reason="no C compiler")

VARIABLES = [Var("a", "input", start=1.0), Var("n", "input", "Integer", start=2), Var("b", "input", start=3.0),
             Var("x", "output"), Var("i", "output", "Integer"), Var("y", "output"), Var("flag", "output", "Boolean"),
             Var("z", "output")]
# x = a, i = n + 1, y = b / 2, flag = (n odd), z = a + b
STEP = "v[3] = v[0]; v[4] = v[1] + 1; v[5] = v[2] / 2; v[6] = fmod(v[1], 2.0) != 0; v[7] = v[0] + v[2]; return 0;"
EXPECTED = {"x": 1.5, "i": 6, "y": 2.0, "flag": True, "z": 5.5}  # after one step with n = 5, a = 1.5, b = 4


@pytest.fixture(scope="module", params=["2.0", "3.0"])
def mixed_fmu(request, tmp_path_factory):
    return build_fmu(tmp_path_factory.mktemp(f"access{request.param[0]}"), "Mixed", VARIABLES, step=STEP,
                     fmi_version=request.param)


@pytest.mark.parametrize("inputs, values", [(["n", "a", "b"], [5, 1.5, 4.0]), (["a", "n", "b"], [1.5, 5, 4]),
                                            (["b", "a", "n"], ["4", 1.5, "5"])])
@pytest.mark.parametrize("names", [["x", "y", "z", "i", "flag"], ["x", "i", "y", "flag", "z"],
                                   ["flag", "z", "i", "x"], ["z", "x", "flag"], ["flag", "i"], ["i"], ["y"], []])
def test_reader_and_writer_keep_the_order_of_the_names(mixed_fmu, inputs, values, names):
    with FMUInstance(mixed_fmu, "plant") as f:
        f.initialize()
        f.writer(inputs)(values)
        f.stepper()(0.0, 0.12)
        got = f.reader(names)()
    assert got == [EXPECTED[n] for n in names]
    assert [type(v) for v in got] == [type(EXPECTED[n]) for n in names]


def test_writer_names_the_variable_of_a_value_it_cannot_take(mixed_fmu):
    with FMUInstance(mixed_fmu, "plant") as f:
        f.initialize()
        with pytest.raises(FMUError, match="'b'.*not a number"):
            f.writer(["a", "b"])([1.0, "four"])
        with pytest.raises(FMUError, match="'n'.*not a whole number"):
            f.writer(["a", "n"])([1.0, 2.5])
