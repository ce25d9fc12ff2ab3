"""The CLI as a user types it: `rcci-cosim plot`, and the documented exit codes of each command
(0 success, 1 a failed check or a failing FMU, 2 unusable input, with one line on stderr)."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread

from cosim.cli.main import main

REFERENCE = Path(__file__).resolve().parents[1] / "models" / "reference"
PSSC_CSV, DSMC_CSV = REFERENCE / "fig2" / "PSSC" / "PSSC.csv", REFERENCE / "fig2" / "DSMC" / "DSMC.csv"


def cosim(*argv, cwd=None):
    return subprocess.run([sys.executable, "-m", "cosim", *map(str, argv)], capture_output=True, text=True, cwd=cwd)


def ink(png: Path) -> float:
    """Share of pixels that are not white."""
    img = imread(str(png))[..., :3]
    return float(np.mean(np.any(img < 0.99, axis=-1)))


def test_plot_overlays_runs_into_one_png(tmp_path):
    out = tmp_path / "fig" / "overlay.png"
    done = cosim("plot", PSSC_CSV, DSMC_CSV, "--out", out, "--labels", "PSSC", "DSMC", "--title", "fig2")
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == f"plot: {out}" and out.is_file()
    one = tmp_path / "one.png"
    assert main(["plot", str(PSSC_CSV), "--out", str(one), "--title", "fig2"]) == 0
    # two runs draw more than one (same title, same panel sizes): the second run's curves are on the figure
    assert ink(out) > ink(one) > 0.02
    h, w = imread(str(out)).shape[:2]
    assert h > 800 and w > 800    # the paper's layout: four panels above each other


def test_plot_default_output_paths(tmp_path):
    a, b = tmp_path / "a" / "PSSC.csv", tmp_path / "b" / "DSMC.csv"
    for src, dst in ((PSSC_CSV, a), (DSMC_CSV, b)):
        dst.parent.mkdir()
        dst.write_bytes(src.read_bytes())
    assert main(["plot", str(a)]) == 0 and a.with_suffix(".png").is_file()          # one CSV: beside it
    assert main(["plot", str(a), str(b)]) == 0 and (tmp_path / "a" / "overlay.png").is_file()


@pytest.mark.parametrize("content, text", [
    ("", "not a result CSV"),
    ('"a","b"\n1,2\n', "not a result CSV"),
    ('"time","cycle","CA50","IMEP","SOI","FQ"\n', "without rows"),
    (None, "no such file"),
], ids=["empty", "other-columns", "header-only", "missing"])
def test_plot_refuses_what_is_not_a_result_csv_with_exit_2(tmp_path, capsys, content, text):
    csv = tmp_path / "x.csv"
    if content is not None:
        csv.write_text(content)
    assert main(["plot", str(csv), "--out", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err
    assert text in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "x.png").exists()


@pytest.mark.parametrize("argv, text", [
    (["plot", str(PSSC_CSV), "--labels", "a", "b"], "2 label(s) for 1 CSV"),
    (["run", "nosuch_scenario"], "nosuch_scenario"),
    (["run", "--controller", "PSSc"], "PSSc: no such file; a controller is an FMU path or one of ours: PSSC, DSMC, PSSC+"),
    (["demo", "--plant", "/no/such.fmu"], "no such file"),
    (["validate", "/no/such.fmu"], "no such file"),
    (["validate", "."], ".: a directory, not an FMU file"),
    (["export-ssp", "nosuch_scenario"], "nosuch_scenario"),
    (["paper", "--only", "nosuch_scenario"], "nosuch_scenario"),
    (["regress"], "give either --record DIR or --baseline DIR"),
])
def test_unusable_input_exits_2_with_one_line(argv, text, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)          # nothing may be written into the project
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert text in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert not (tmp_path / "models").exists()  # refused before any FMU is built


@pytest.mark.parametrize("argv", [["run", "--set", "cv_CA50=2"], ["run", "--set", "plant.cv_CA50", "2"],
                                  ["run", "fig2", "--set", "plant.cv_CA50", "2"],
                                  ["export-ssp", "--set", "controller.N", "4"]])
def test_a_set_without_its_value_names_the_name_value_syntax(argv, capsys):
    with pytest.raises(SystemExit) as info:
        main(argv)
    err = capsys.readouterr().err
    assert info.value.code == 2 and "expected plant.NAME=VALUE or controller.NAME=VALUE" in err, err
    assert "unrecognized arguments" not in err and "no scenario" not in err
    if "." in argv[argv.index("--set") + 1]:
        assert f"one word: {argv[argv.index('--set') + 1]}=VALUE" in err


@pytest.mark.parametrize("argv", [[], ["run", "--no-such-option"], ["run", "--order", "sideways"],
                                  ["build", "--only", "NoSuchFMU"]],
                         ids=["no-command", "unknown-option", "bad-choice", "unknown-fmu"])
def test_usage_errors_exit_2(argv):
    done = cosim(*argv)
    assert done.returncode == 2, done.stderr
    assert "usage:" in done.stdout + done.stderr and "Traceback" not in done.stderr


@pytest.mark.parametrize("setting, text", [
    ("controller.N=abc", "value 'abc' for Integer variable 'N': not an integer"),
    ("plant.PR=abc", "value 'abc' for Real variable 'PR': not a number"),
    # fmi2Integer is 32 bits: ctypes wrapped 2**32 + 1 into seed 1 while the metadata recorded 4294967297
    ("plant.seed=4294967297", "value '4294967297' for Integer variable 'seed': outside the range of its type, "
                              "-2147483648 .. 2147483647"),
])
def test_set_value_the_fmu_type_cannot_hold_exits_2_with_one_line(setting, text, plant_fmu, built, tmp_path):
    done = cosim("run", "fig2", "--plant", plant_fmu, "--controller", built("PSSC"), "--cycles", 2,
                 "--out", tmp_path, "--set", setting)
    assert done.returncode == 2 and done.stderr.strip().endswith(text), done.stderr
    assert len(done.stderr.strip().splitlines()) == 1 and not (tmp_path / "PSSC.csv").exists(), done.stderr


def test_set_integer_accepts_a_whole_number_as_typed(plant_fmu, built, tmp_path):
    done = cosim("run", "fig2", "--plant", plant_fmu, "--controller", built("PSSC"), "--cycles", 2,
                 "--out", tmp_path, "--set", "controller.N=4.0", "--set", "plant.seed=2147483647")
    assert done.returncode == 0, done.stderr
    import json
    params = json.loads((tmp_path / "PSSC.json").read_text())["parameters"]
    assert params["controller"]["N"] == 4 and params["plant"]["seed"] == 2147483647


def test_a_bad_order_in_a_scenario_file_names_the_file(plant_fmu, built, tmp_path):
    scenario = tmp_path / "sideways.toml"
    scenario.write_text('cycles = 3\norder = "sideways"\n[targets]\nCA50 = [[1, 8.0]]\nIMEP = [[1, 600.0]]\n')
    done = cosim("run", scenario, "--plant", plant_fmu, "--controller", built("DSMC"), "--out", tmp_path)
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip() == f"error: {scenario}: order = 'sideways': use one of gauss-seidel, jacobi"


def test_build_help_names_every_controller_it_builds_on_a_model(capsys):
    with pytest.raises(SystemExit):
        main(["build", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "with --model: PSSC, DSMC, PSSCplus)" in text and "controller FMUs (PSSC, DSMC, PSSCplus) on it" in text
    assert main(["build", "--model", "m.json", "--only", "RCCIEngine"]) == 2
    assert "--only RCCIEngine with --model: a design model makes controllers only" in capsys.readouterr().err


def test_run_resolves_its_plan_once_and_explains_the_paper_pssc_offset(plant_fmu, built, tmp_path, monkeypatch,
                                                                       capsys):
    """The default job (fig2, the paper's PSSC): the plan is resolved in the worker only, and the output says
    why the steady offsets are there and what removes them; the PSSC+ (offset-free) gets no such note."""
    from cosim.loop import plan

    calls = []
    real = plan.make_plan
    monkeypatch.setattr(plan, "make_plan", lambda *a, **k: calls.append(a) or real(*a, **k))
    assert main(["run", "--plant", str(plant_fmu), "--controller", str(built("PSSC")), "--out", str(tmp_path)]) == 0
    assert calls == []
    out = capsys.readouterr().out
    assert "note: steady offsets on targets the controller deems reachable: CA50 -0.36 (cycles 1-25)" in out, out
    assert "no disturbance estimate (offset_free off, as the paper's PSSC)" in out and "--controller PSSC+" in out
    assert main(["run", "--plant", str(plant_fmu), "--controller", str(built("PSSCplus")), "--out",
                 str(tmp_path / "plus")]) == 0
    assert "note: steady offsets" not in capsys.readouterr().out


def test_every_subcommand_declares_a_loop_option_with_the_one_shared_help():
    """--plant, --controller, --map, ... mean the same in every subcommand that takes them: the help of each
    starts with the one text of cosim.cli.common.LOOP_OPTIONS (a subcommand may only add what it means there)."""
    from cosim.cli import main as cli
    from cosim.cli.common import LOOP_OPTIONS

    subs = {name: sub for name, (_, sub) in cli.subcommands().items()}
    shared = {flag: kwargs["help"] for flag, kwargs in LOOP_OPTIONS.values()}
    found = {}
    for name, sub in subs.items():
        for action in cli.options(sub):
            flag = action.option_strings[0] if action.option_strings else None
            if flag in shared and name not in ("fuzz", "linearize" if flag == "--cycles" else ""):
                found.setdefault(flag, []).append(name)
                if (name, flag) not in (("regress", "--controller"), ("build", "--set")):  # other meanings there
                    assert action.help.startswith(shared[flag]), (name, flag, action.help)
    assert {"run", "export-ssp", "regress", "demo", "linearize", "paper"} <= set(found["--plant"])
    assert {"run", "export-ssp", "regress", "demo", "linearize", "validate", "campaign"} <= set(found["--map"])
