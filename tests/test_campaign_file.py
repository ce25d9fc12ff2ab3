"""Campaign files: parsing, one-line errors, expansion into jobs, job ids, statistics."""
from __future__ import annotations

from pathlib import Path

import pytest

from cosim.tools import campaign

FIG5 = Path(__file__).resolve().parents[1] / "models" / "campaigns" / "fig5_seeds.toml"


def _write(tmp_path, text: str) -> Path:
    p = tmp_path / "c.toml"
    p.write_text(text)
    return p


def test_fig5_campaign_expands_to_400_distinct_jobs(built):
    camp = campaign.load_campaign(FIG5)
    fmus = built("RCCIEngine").parent
    built("PSSC"), built("DSMC")
    jobs = campaign.expand(camp, fmus)
    assert len(jobs) == 2 * 2 * 100 and len({j.id for j in jobs}) == 400
    first = jobs[0]
    assert (first.scenario, first.controller, first.seed, first.point) == ("fig5a", "PSSC", 1, ())
    args = first.run_args("OUT")
    assert args[:2] == ["run", first.run.scenario] and args[-2:] == ["--out", "OUT"]
    assert args[args.index("--set") + 1] == "plant.seed=1" and "--order" in args
    # the id is a function of the specification: the same on a second expansion
    assert [j.id for j in campaign.expand(camp, fmus)] == [j.id for j in jobs]


def test_grid_and_set_enter_the_jobs_and_their_ids(tmp_path, built):
    fmus = built("RCCIEngine").parent
    built("PSSC")
    p = _write(tmp_path, 'scenarios = ["fig2"]\ncontrollers = ["PSSC"]\nseeds = [3, 4]\ncycles = 5\n'
                         '[set]\n"plant.cv_CA50" = 2.0\n[grid]\n"controller.N" = [3, 5]\n"controller.beta_CA50" = [-0.5]\n')
    camp = campaign.load_campaign(p)
    assert camp.name == "c" and camp.set == {"plant.cv_CA50": "2.0"}
    jobs = campaign.expand(camp, fmus)
    assert [(j.seed, j.point_label) for j in jobs] == [
        (3, "controller.N=3, controller.beta_CA50=-0.5"), (3, "controller.N=5, controller.beta_CA50=-0.5"),
        (4, "controller.N=3, controller.beta_CA50=-0.5"), (4, "controller.N=5, controller.beta_CA50=-0.5")]
    assert jobs[0].run.set == ["plant.seed=3", "plant.cv_CA50=2.0", "controller.N=3", "controller.beta_CA50=-0.5"]
    assert "--cycles" in jobs[0].run_args("x") and len({j.id for j in jobs}) == 4
    # any change of the specification changes the id
    p2 = _write(tmp_path, p.read_text().replace("cycles = 5", "cycles = 6"))
    assert {j.id for j in campaign.expand(campaign.load_campaign(p2), fmus)}.isdisjoint({j.id for j in jobs})


@pytest.mark.parametrize("text, message", [
    ('controllers = ["PSSC"]\nseeds = [1]', "scenarios = None: must be a non-empty list"),
    ('scenarios = ["fig2"]\ncontrollers = ["PSSC"]\nseeds = [1]\nseed = 3', "unknown key(s) seed"),
    ('scenarios = ["fig2"]\ncontrollers = ["PSSC"]\nseeds = { from = 1 }', "seeds = {'from': 1}: expected"),
    ('scenarios = ["fig2"]\ncontrollers = ["PSSC"]\nseeds = [1, 1]', "names one seed twice"),
    ('scenarios = ["fig2"]\ncontrollers = ["PSSC"]\nseeds = [-1]', "expected a list of integers >= 0"),
    ('scenarios = ["fig2"]\ncontrollers = ["PSSC"]\nseeds = [1]\norder = "zigzag"', "order = 'zigzag'"),
    ('scenarios = ["fig2"]\ncontrollers = ["PSSC"]\nseeds = [1]\ncycles = 0', "cycles = 0: must be an integer >= 1"),
    ('scenarios = ["fig2"]\ncontrollers = ["PSSC"]\nseeds = [1]\n[set]\n"N" = 3', "key 'N': expected plant.NAME"),
    ('scenarios = ["fig2"]\ncontrollers = ["PSSC"]\nseeds = [1]\n[set]\n"plant.seed" = 3', "the campaign's `seeds`"),
    ('scenarios = ["fig2"]\ncontrollers = ["PSSC"]\nseeds = [1]\n[grid]\n"controller.N" = []', "non-empty list"),
    ('scenarios = ["fig2"]\ncontrollers = ["PSSC"]\nseeds = [1]\n[set]\n"controller.N" = 3\n[grid]\n'
     '"controller.N" = [3]', "both in [set] and in [grid]"),
    ('scenarios = ["fig2"\n', "not valid TOML"),
])
def test_unusable_files_give_one_line_errors(tmp_path, text, message):
    with pytest.raises(campaign.CampaignError) as info:
        campaign.load_campaign(_write(tmp_path, text))
    assert message in str(info.value) and "\n" not in str(info.value)


def test_missing_files_are_named(tmp_path, built):
    fmus = built("RCCIEngine").parent
    built("PSSC")
    p = _write(tmp_path, 'scenarios = ["fig2"]\ncontrollers = ["nowhere/X.fmu"]\nseeds = [1]')
    with pytest.raises(campaign.CampaignError, match="controller 'nowhere/X.fmu': no such file"):
        campaign.expand(campaign.load_campaign(p), fmus)
    p = _write(tmp_path, 'scenarios = ["nope"]\ncontrollers = ["PSSC"]\nseeds = [1]')
    with pytest.raises(ValueError, match="no scenario 'nope'"):
        campaign.expand(campaign.load_campaign(p), fmus)


def test_stats_and_paired_differences():
    st = campaign.stats([1.0, 2.0, 3.0, 4.0, float("nan")])
    assert st["n"] == 4 and st["mean"] == 2.5 and st["p50"] == 2.5
    assert abs(st["std"] - 1.2909944487358056) < 1e-12 and abs(st["p5"] - 1.15) < 1e-12
    rows = [{"status": "completed", "scenario": "s", "point": "", "controller": c, "seed": seed, "CA50_rms": v}
            for c, seed, v in [("PSSC", 1, 1.0), ("DSMC", 1, 1.5), ("PSSC", 2, 2.0), ("DSMC", 2, 1.0),
                               ("PSSC", 3, 9.0)]]  # seed 3 has no DSMC partner
    d = campaign.paired(rows, "PSSC", "DSMC", "s", "", "CA50_rms")
    assert d == [-0.5, 1.0] and campaign.tally(d + [1e-14]) == "1/1/1"


def test_unknown_parameter_is_refused_before_any_job_runs(tmp_path, built, capsys):
    from cosim.cli.main import main

    fmus = built("RCCIEngine").parent
    built("DSMC")
    p = _write(tmp_path, 'scenarios = ["fig2"]\ncontrollers = ["DSMC"]\nseeds = [1, 2]\n'
                         '[grid]\n"controller.horizon" = [3, 5]\n')
    assert main(["campaign", str(p), "--out", str(tmp_path / "out"), "--fmus", str(fmus)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "horizon" in err[0] and not (tmp_path / "out" / "runs").exists(), err
    assert main(["campaign", str(p), "--fmus", str(fmus), "--step-timeout", "-1"]) == 2


def test_a_set_the_fmu_refuses_names_the_campaign_file(tmp_path, built, capsys):
    from cosim.cli.main import main

    fmus = built("RCCIEngine").parent
    built("DSMC")
    p = _write(tmp_path, 'scenarios = ["fig2"]\ncontrollers = ["DSMC"]\nseeds = [1]\n[set]\n"plant.cv_CA5O" = 2.0\n')
    assert main(["campaign", str(p), "--out", str(tmp_path / "out"), "--fmus", str(fmus)]) == 2
    [err] = capsys.readouterr().err.strip().splitlines()
    assert err.startswith(f"error: {p}: scenario fig2 x controller DSMC ([set], [grid], map): ") and "cv_CA5O" in err


def test_seeds_keeps_the_first_seeds_with_the_whole_campaigns_job_ids(tmp_path, built, capsys):
    from cosim.cli.main import main

    fmus = built("RCCIEngine").parent
    built("DSMC")
    p = _write(tmp_path, 'scenarios = ["fig2"]\ncontrollers = ["DSMC"]\nseeds = { from = 7, count = 5 }\ncycles = 3\n')
    whole = campaign.expand(campaign.load_campaign(p), fmus)
    assert main(["campaign", str(p), "--out", str(tmp_path / "out"), "--fmus", str(fmus), "--seeds", "2"]) == 0
    done = sorted(d.name for d in (tmp_path / "out" / "runs").iterdir())
    assert done == sorted(j.id for j in whole[:2])
    assert "campaign c: 2 jobs" in capsys.readouterr().err
    for bad in ("0", "6"):
        assert main(["campaign", str(p), "--fmus", str(fmus), "--seeds", bad]) == 2
        assert f"--seeds {bad}: {p} has 5 seed(s); keep 1 .. 5 of them" in capsys.readouterr().err
