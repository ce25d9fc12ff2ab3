"""cosim.runtime.tasks: only registered functions reach a worker, by name and defining module."""
from __future__ import annotations

import pytest

from cosim.runtime import isolation, tasks
from cosim.runtime.jobs import execute


def test_a_registered_task_travels_as_its_name_and_module_and_resolves_to_itself():
    assert tasks.reference(execute) == ("job", "cosim.runtime.jobs")
    assert tasks.resolve("job", "cosim.runtime.jobs") is execute


def test_a_function_that_is_not_registered_never_reaches_a_worker():
    def helper():
        return 1

    with pytest.raises(TypeError, match="not a registered task"):
        isolation.call(helper, {}, {})


def test_an_unknown_task_name_is_refused_naming_the_known_ones():
    with pytest.raises(ValueError, match=r"unknown task 'jobb'.*known: .*\bjob\b"):
        tasks.resolve("jobb", "cosim.runtime.jobs")


def test_one_name_for_two_functions_is_refused():
    def first():
        pass

    def second():
        pass

    tasks.task("test-only")(first)
    try:
        with pytest.raises(ValueError, match="registered twice"):
            tasks.task("test-only")(second)
    finally:
        del tasks.REGISTRY["test-only"]

