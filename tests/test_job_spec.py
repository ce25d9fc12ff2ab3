"""cosim.runtime.jobs.JobSpec: the one description of a run, as data and as `rcci-cosim run` arguments."""
from __future__ import annotations

import pytest

from cosim.cli.main import parser
from cosim.runtime.jobs import JobSpec


def test_a_spec_as_run_arguments_parses_back_to_the_same_run():
    spec = JobSpec("fig2", "P.fmu", "C.fmu", "out", order="jacobi", cycles=7, map="m.toml",
                   set=["plant.seed=3", "controller.N=4"], step_timeout=9.5, strict=True, preview=2)
    args = parser().parse_args(spec.run_args())
    assert (args.command, args.scenario, args.plant, args.controller, args.out) == ("run", "fig2", "P.fmu", "C.fmu",
                                                                                     "out")
    assert (args.order, args.cycles, args.map, args.set) == ("jacobi", 7, "m.toml", ["plant.seed=3", "controller.N=4"])
    assert (args.step_timeout, args.strict, args.preview) == (9.5, True, 2)
    assert spec.run_args("elsewhere")[-2:] == ["--out", "elsewhere"]


def test_default_options_stay_out_of_the_run_arguments():
    assert JobSpec("fig2", "P.fmu", "C.fmu", "out").run_args() == [
        "run", "fig2", "--plant", "P.fmu", "--controller", "C.fmu", "--out", "out"]


def test_a_seed_override_has_no_run_option_and_is_refused():
    with pytest.raises(ValueError, match="seed override"):
        JobSpec("fig2", "P.fmu", "C.fmu", "out", seed=4).run_args()
