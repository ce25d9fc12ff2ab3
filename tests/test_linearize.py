"""`rcci-cosim linearize`: identification through FMI only, reproducible."""
from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cosim.tools import linearize as lin
from fmu_controller.linear_model import LinearModel

COMMITTED = Path(__file__).resolve().parents[1] / "models" / "rcci_linear.json"


def linearize(plant_fmu, out):
    done = subprocess.run([sys.executable, "-m", "cosim", "linearize", "--plant", str(plant_fmu), "--out", str(out)],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr
    return json.loads(Path(out).read_text()), done.stdout


def test_linearize_writes_a_usable_model(plant_fmu, tmp_path):
    model, stdout = linearize(plant_fmu, tmp_path / "lin.json")
    assert "eig(A)" in stdout and "cond(CB)" in stdout
    a = model["analysis"]
    assert a["rank_CB"] == 2  # relative degree one in both outputs
    assert a["observability_rank"] == 4  # T_soc, P_soc observable from CA50, IMEP
    assert a["spectral_radius"] < 1.0  # stable cycle map
    fit = model["fit"]["free_run_nrmse"]
    assert fit["CA50"] < 0.25 and fit["IMEP"] < 0.25
    lm = LinearModel.from_json(tmp_path / "lin.json")  # the controllers' loader accepts it
    assert lm.A.shape == (4, 4) and lm.B.shape == (4, 2)
    from fmu_controller.steady_map import SteadyStateMap   # the plant's steady-state map (PSSC+ steady_map)
    ssm = SteadyStateMap.from_model(lm)
    assert ssm is not None and max(model["steady_state_map"]["settled"].values()) < 1e-6
    assert np.all(np.abs(ssm.error(lm.u0[None])) < [0.02, 0.3])        # the map agrees with the model at u0
    assert np.all((ssm.lag > 0.1) & (ssm.lag < 0.6))                     # measured 0.38 (CA50), 0.25 (IMEP)
    fit = model["steady_state_map"]["lag_fit"]["rms"]["CA50"]
    assert fit["rms_lagged"] <= fit["rms_static"] < fit["rms_without_map"]


def test_linearize_is_reproducible_and_matches_the_committed_model(plant_fmu, tmp_path):
    first, _ = linearize(plant_fmu, tmp_path / "a.json")
    second, _ = linearize(plant_fmu, tmp_path / "b.json")
    for key in ("A", "B", "x0", "u0"):
        assert first[key] == second[key]
    committed = json.loads(COMMITTED.read_text())
    for key in ("A", "B", "C", "x0", "u0"):
        np.testing.assert_allclose(first[key], committed[key], rtol=1e-8, atol=1e-10,
                                   err_msg=f"{key}: models/rcci_linear.json is stale: re-run `rcci-cosim linearize --out "
                                           "models/rcci_linear.json --force`")
    assert first["steady_state_map"] == second["steady_state_map"]
    for name, w in committed["steady_state_map"]["lag_weights"].items():
        np.testing.assert_allclose(first["steady_state_map"]["lag_weights"][name], w, rtol=1e-9, atol=1e-12)
    for name in ("CA50", "IMEP"):
        np.testing.assert_allclose(first["steady_state_map"]["values"][name],
                                   committed["steady_state_map"]["values"][name], rtol=1e-9, atol=1e-9)


def test_linearize_rejects_a_missing_plant(tmp_path):
    done = subprocess.run([sys.executable, "-m", "cosim", "linearize", "--plant", str(tmp_path / "nope.fmu"),
                           "--out", str(tmp_path / "x.json")], capture_output=True, text=True)
    assert done.returncode == 2, done.stderr  # 2 = unusable input (missing file)
    assert "no such file" in done.stderr and "Traceback" not in done.stderr


@pytest.mark.parametrize("kwargs, text", [
    ({"cycles": 0}, "cycles = 0: need an integer >= 100"),
    ({"cycles": 3}, "cycles = 3: need an integer >= 100"),
    ({"cycles": 99}, "cycles = 99"),
    ({"cycles": 150.0}, "cycles = 150.0"),
    ({"seed": -1}, "seed = -1: need an integer >= 0"),
    ({"seed": 1.5}, "seed = 1.5"),
    ({"seed": True}, "seed = True"),
    ({"settle_cycles": 0}, "settle_cycles = 0"),
    ({"holdout": 1.0}, "holdout = 1.0"),
    ({"amplitude_FQ": float("nan")}, "amplitude_FQ = nan"),
])
def test_identify_rejects_unusable_settings_before_loading_the_fmu(tmp_path, kwargs, text):
    with pytest.raises(ValueError, match=re.escape(text)):
        lin.identify(tmp_path / "never_read.fmu", **kwargs)  # refused before the file is even looked at


def test_write_model_refuses_non_finite_numbers(tmp_path):
    out = tmp_path / "m.json"
    with pytest.raises(ValueError, match="non-finite"):
        lin.write_model({"fit": {"free_run_nrmse": {"CA50": float("inf")}}}, out)
    assert not out.exists()
    lin.write_model({"fit": {"free_run_nrmse": {"CA50": 0.1}}}, out)
    assert json.loads(out.read_text(), parse_constant=lambda c: pytest.fail(f"non-strict JSON: {c}"))


@pytest.mark.parametrize("args, text", [(["--cycles", "3"], "cycles = 3: need an integer >= 100"),
                                        (["--cycles", "0"], "cycles = 0"), (["--seed", "-1"], "seed = -1")])
def test_linearize_cli_refuses_unusable_settings_with_exit_2(plant_fmu, tmp_path, args, text):
    out = tmp_path / "lin.json"
    done = subprocess.run([sys.executable, "-m", "cosim", "linearize", "--plant", str(plant_fmu), "--out", str(out),
                           *args], capture_output=True, text=True)
    assert done.returncode == 2, done.stdout + done.stderr
    assert text in done.stderr and "Traceback" not in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1 and not out.exists()


def test_build_model_with_bounds_that_need_17_digits(tmp_path):
    """`build --model` on a model whose design box needs 17 significant digits (as `linearize --cycles 200`
    writes it): pythonfmu's "%.16g" start values made the build refuse its own FMUs (exit 2)."""
    from fmpy import read_model_description

    data = json.loads(COMMITTED.read_text())
    imep = [119.80776739737695, 1198.0776739737694]  # measured: linearize --cycles 200 on our engine
    assert float(f"{imep[0]:.16g}") != imep[0]
    data["design"] = {"input_box": {"SOI": [22.0, 58.0], "FQ": [13.0, 25.0]},
                      "output_box": {"CA50": [-14.40038348884908, 25.59961651115092], "IMEP": imep}}
    (tmp_path / "m.json").write_text(json.dumps(data))
    done = subprocess.run([sys.executable, "-m", "cosim", "build", "--model", str(tmp_path / "m.json"),
                           "--out", str(tmp_path / "fmus")], capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr
    starts = {v.name: v.start for v in read_model_description(str(tmp_path / "fmus" / "DSMC.fmu")).modelVariables}
    assert float(starts["IMEP_min"]) == imep[0] and float(starts["IMEP_max"]) == imep[1]


def test_linearize_without_out_writes_beside_the_user_never_over_a_file_and_warns_of_clamping(
        plant_fmu, tmp_path, monkeypatch, capsys):
    """No --out: <plant stem>_linear.json in the current folder (never models/rcci_linear.json); an existing
    file stays unless --force; an operating point the plant clamps (SOI 200 CAD) is reported."""
    from cosim.cli.main import main

    monkeypatch.chdir(tmp_path)
    argv = ["linearize", "--plant", str(plant_fmu), "--cycles", "100", "--soi", "200", "--fq", "19"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    written = tmp_path / f"{plant_fmu.stem}_linear.json"
    assert f"wrote {written}" in out and not (tmp_path / "models").exists()
    assert "warning: the plant FMU logged 1 warning(s) while it was excited" in out and "clamped to 90" in out
    assert json.loads(written.read_text())["identification"]["plant_warnings"]
    before = written.read_bytes()
    assert main(argv) == 2
    assert "exists: not overwritten (give --force to overwrite it" in capsys.readouterr().err
    assert written.read_bytes() == before
    assert lin.check_out(written, force=True) == written
    with pytest.raises(FileExistsError):
        lin.write_model({"a": 1}, written)
