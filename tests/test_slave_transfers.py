"""fmu_common/slave.py: a typed get or set of our pythonfmu slaves moves the values of attribute variables,
list elements (``slot``) and variables with their own accessors alike, called as pythonfmu's C++ calls it."""
from __future__ import annotations

import math

from pythonfmu import Integer, Real

from fmu_common import INPUT, OUTPUT, CycleSlave


class Slots(CycleSlave):
    """A slave of every kind of variable: attributes, list elements and one with its own accessors."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.a, self.out, self.n = 1.0, 2.0, 3
        self.items = [10.0, 20.0]
        self.store = {"own": 5.0}
        self.add(Real("a", **INPUT))
        self.add(Real("item[1]", **INPUT), slot=(self.items, 0))
        self.add(Real("own", getter=lambda: self.store["own"], setter=lambda v: self.store.__setitem__("own", v),
                      **INPUT))
        self.add(Real("item[2]", **INPUT), slot=(self.items, 1))
        self.add(Real("out", **OUTPUT))
        self.add(Integer("n", **INPUT))

    def initialize_model(self) -> None:
        pass

    def advance(self, current_time: float, t_end: float) -> bool:
        self.out = self.a + self.items[0] + self.store["own"]
        return True


def test_one_set_and_get_reach_attributes_list_elements_and_own_accessors():
    s = Slots(instance_name="slots", resources=None)
    vrs = [0, 1, 2, 3]                                  # a, item[1], own, item[2]
    for values in ([1.5, 11.0, 6.0, 21.0], [2.5, 12.0, 7.0, 22.0]):      # the second time: the resolved transfer
        s.set_real(vrs, values)
        assert (s.a, s.items, s.store["own"]) == (values[0], [values[1], values[3]], values[2])
        assert s.get_real(vrs) == values and "own" not in vars(s)
    s.setup_experiment(0.0)
    s.enter_initialization_mode()
    s.exit_initialization_mode()
    assert s.do_step(0.0, 0.1) and s.get_real([4]) == [2.5 + 12.0 + 7.0]
    logged = []
    s.log = lambda message, *args, **kwargs: logged.append(message)
    s.store["own"] = math.inf                         # a non-finite output fails the step, naming it
    assert not s.do_step(0.1, 0.1) and "non-finite output out" in logged[-1]


def test_a_reference_of_another_type_in_a_batch_is_a_host_error_naming_it():
    s = Slots(instance_name="slots", resources=None)
    s.log = lambda message, status=None, category=None, debug=False: logged.append(message)
    logged = []
    assert s.get_real([0, 5]) == [math.nan, math.nan]   # 5 is the Integer n
    assert s.get_integer([5]) == [3]
    s.set_real([5, 0], [4.0, 9.0])
    assert s.n == 3 and s.a == 1.0 and any("fmi2SetReal" in m and "valueReference=5" in m for m in logged), logged
