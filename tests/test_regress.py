"""rcci-cosim regress: our FMUs pass against the committed baseline; variants built here fail.

Every run of regress is its own ``python -m cosim run`` process, so two
versions of one FMU (same model name and modules) give their own results
even in one pytest process that loaded the other version itself.
"""
from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from fmpy.util import read_csv

from cosim.loop import master

from cosim.tools import regress
from cosim.tools.build import build_variant
from cosim.cli.main import main
from cosim.loop.scenario import load_scenario

REFERENCE = Path(__file__).resolve().parents[1] / "models" / "reference"


@pytest.fixture(scope="module")
def ours(built):
    """Folder holding our three FMUs, freshly built for this session."""
    paths = [built(n) for n in ("RCCIEngine", "PSSC", "DSMC")]
    return paths[0].parent


def _rows(out: str, signal: str):
    """(result, max dev, at cycle, first fail) rows of ``signal`` in the printed tables."""
    pat = re.compile(rf"^\s+{re.escape(signal)}\s+(pass|FAIL)\s+(\S+)\s+(\S+)\s+(\S+)", re.M)
    return pat.findall(out)


def test_our_fmus_pass_against_committed_baseline(ours, tmp_path, capsys):
    manifest = json.loads((REFERENCE / "manifest.json").read_text())
    assert len(manifest["entries"]) == 12 and manifest["tolerances"]["CA50"] == [1e-3, 1e-5]
    code = main(["regress", "--baseline", str(REFERENCE), "--fmus", str(ours), "--report", str(tmp_path)])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "PASS: 12 of 12 runs" in out and (tmp_path / "report.md").is_file()
    assert len(_rows(out, "CA50")) == 12 and not list(tmp_path.glob("*.png"))


def test_perturbed_plant_fails_naming_signal_and_cycle(ours, tmp_path, capsys):
    variant = build_variant("RCCIEngine", tmp_path / "variant", {"cv_CA50": 0.3})
    code = main(["regress", "--baseline", str(REFERENCE), "--fmus", str(ours), "--plant", str(variant),
                 "--scenarios", "fig2", "--report", str(tmp_path / "report")])
    out = capsys.readouterr().out
    assert code == 1, out
    rows = _rows(out, "CA50")
    assert len(rows) == 2 and all(r[0] == "FAIL" and int(r[2]) >= 1 and int(r[3]) >= 1 for r in rows)
    assert "fig2 / PSSC: FAIL" in out and "fig2 / DSMC: FAIL" in out
    assert all(r[0] == "pass" for r in _rows(out, "CA50_ref"))  # the targets are the scenario's
    md = (tmp_path / "report" / "report.md").read_text()
    assert "| CA50 | **FAIL** |" in md and (tmp_path / "report" / "fig2_PSSC_CA50.png").is_file()


def test_other_beta_controller_fails_and_versions_stay_apart(ours, built, tmp_path, capsys):
    """A PSSC with another beta (same model name and modules) against the baseline of ours, in a
    process that has itself loaded our PSSC: each version gives its own, different results."""
    sc = load_scenario(REFERENCE / "scenarios" / "fig2.toml")
    own = master.run(built("RCCIEngine"), built("PSSC"), sc, tmp_path / "inproc", cycles=100)  # v1 loaded here
    variant = build_variant("PSSC", tmp_path / "variant", {"beta_CA50": -0.2})
    code = main(["regress", "--baseline", str(REFERENCE), "--fmus", str(ours), "--controller", str(variant),
                 "--scenarios", "fig2", "--report", str(tmp_path / "r2")])
    out = capsys.readouterr().out
    assert code == 1, out
    assert "fig2 / PSSC: FAIL" in out and "DSMC" not in out.split("fig2 / PSSC")[1]
    assert _rows(out, "SOI")[0][0] == "FAIL" and _rows(out, "CA50")[0][0] == "FAIL"
    cand = read_csv(str(tmp_path / "r2" / "runs" / "fig2" / "PSSC" / "PSSC.csv"))
    ref = read_csv(str(REFERENCE / "fig2" / "PSSC" / "PSSC.csv"))
    mine = read_csv(str(own.csv))
    # v1 in this process = the baseline, to round-off (other numpy/scipy builds change the last bits)
    assert np.max(np.abs(mine["CA50"] - ref["CA50"])) < 1e-9
    assert np.max(np.abs(cand["CA50"] - ref["CA50"])) > 0.01            # v2 in its process: its own results
    # and v1 again, after v2, in the same call sequence: passes
    assert main(["regress", "--baseline", str(REFERENCE), "--fmus", str(ours), "--controller", str(built("PSSC")),
                 "--scenarios", "fig2", "--report", str(tmp_path / "r3")]) == 0
    capsys.readouterr()


@pytest.mark.parametrize("argv, text", [
    (["--baseline", "/no/such/baseline"], "no such baseline folder"),
    (["--baseline", str(REFERENCE), "--tolerance", "CA50=0.1"], "expected SIGNAL=ABS,REL"),
    (["--baseline", str(REFERENCE), "--plant", "/no/such.fmu"], "no such file"),
    (["--baseline", str(REFERENCE), "--scenarios", "nosuch"], "not in the baseline"),
    # a misspelt signal left the default band in place (or compared what was to be ignored), silently
    (["--baseline", str(REFERENCE), "--scenarios", "fig2", "--tolerance", "CA5O=0.1,0"],
     "signal(s) CA5O not in the baseline"),
    (["--baseline", str(REFERENCE), "--scenarios", "fig2", "--ignore", "misfires"],
     "signal(s) misfires not in the baseline"),
    (["--baseline", str(REFERENCE), "--scenarios", "fig2", "--jobs", "0"], "--jobs 0: must be >= 1"),
])
def test_unusable_input_exit_2_one_line(argv, text, capsys, tmp_path):
    assert main(["regress"] + argv + ["--report", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert text in err and len(err.strip().splitlines()) == 1


def test_compare_csv_band_and_cycle(tmp_path):
    head = '"time","cycle","CA50","status"\n'
    (tmp_path / "a.csv").write_text(head + "0.12,1,5.0,0\n0.24,2,6.0,0\n0.36,3,7.0,0\n")
    (tmp_path / "b.csv").write_text(head + "0.12,1,5.0005,0\n0.24,2,6.2,0\n0.36,3,7.0,1\n")
    res = {s.name: s for s in regress.compare_csv(tmp_path / "a.csv", tmp_path / "b.csv", {})[0]}
    assert res["CA50"].ok is False and res["CA50"].cycle == 2 and res["CA50"].first_fail == 2
    assert abs(res["CA50"].max_dev - 0.2) < 1e-12 and res["CA50"].n_fail == 1  # 5e-4 is inside 1e-3 + 1e-5*5
    assert res["status"].ok is False and res["status"].cycle == 3 and res["time"].ok
    assert regress.parse_tolerances(["CA50=0.5,0"]) == {"CA50": (0.5, 0.0)}
    res = {s.name: s for s in regress.compare_csv(tmp_path / "a.csv", tmp_path / "b.csv", {"CA50": (0.5, 0)},
                                                  ignore=["status"])[0]}
    assert res["CA50"].ok and "status" not in res


def test_compare_to_picks_the_baseline_controller(ours, tmp_path, capsys):
    """Our DSMC compared with --compare-to PSSC replaces the baseline's PSSC runs; on fig3 (FQ_min
    binds) it deviates from them (on fig2 nothing binds and the two laws agree to 1e-13); a label the
    baseline lacks is unusable input."""
    argv = ["regress", "--baseline", str(REFERENCE), "--fmus", str(ours), "--controller", str(ours / "DSMC.fmu"),
            "--scenarios", "fig3", "--report", str(tmp_path)]
    assert main(argv + ["--compare-to", "PSSC"]) == 1
    out = capsys.readouterr().out
    assert "fig3 / PSSC: FAIL" in out and "fig3 / DSMC" not in out
    assert _rows(out, "SOI")[0][0] == "FAIL"
    assert main(argv + ["--compare-to", "MPC"]) == 2
    assert "choose one with --compare-to" in capsys.readouterr().err


def test_a_failing_candidate_run_fails_even_where_its_rows_match(test_fmus, tmp_path, capsys):
    """Exit 1 for a run that fails, not only for one that deviates: the baseline has 8 cycles of the
    identity plant; the rerun's scenario asks for 9 and the plant discards cycle 9, so the 8 rows it
    wrote match the baseline exactly and only the failed run makes the comparison fail."""
    scenario = tmp_path / "small.toml"
    scenario.write_text("cycles = 8\n[targets]\nCA50 = [[1, 1.0]]\nIMEP = [[1, 600.0], [5, 500.0]]\n")
    base = tmp_path / "base"
    fmus = ["--plant", str(test_fmus["identity"]), "--controller", str(test_fmus["counter"])]
    assert main(["regress", "--record", str(base), "--scenarios", str(scenario)] + fmus) == 0
    compare = ["regress", "--baseline", str(base), "--report", str(tmp_path / "report")] + fmus
    assert main(compare) == 0
    copy = base / "scenarios" / "small.toml"
    copy.write_text(copy.read_text().replace("cycles = 8", "cycles = 9") + "[plant]\nfail_mode = 1\nfail_at = 9\n")
    capsys.readouterr()
    assert main(compare) == 1
    out = capsys.readouterr().out
    assert "the candidate run failed (exit 1)" in out and "deliberate discard at cycle 9" in out
    assert "FAIL: 0 of 1 runs" in out
    assert {r[0] for r in _rows(out, "CA50") + _rows(out, "SOI") + _rows(out, "IMEP")} == {"pass"}
