"""cosim.loop.metrics on small result CSVs whose metrics are worked out by hand."""
from __future__ import annotations

import json

import numpy as np
import pytest

from cosim.loop import metrics

HEAD = "time,cycle,CA50_ref,IMEP_ref,CA50_adm,IMEP_adm,CA50,IMEP,SOI,FQ,status,misfire"


def write_run(path, rows, meta=None, timing=None):
    """rows: (CA50_ref, IMEP_ref, CA50_adm, IMEP_adm, CA50, IMEP, SOI, FQ, status, misfire) per cycle."""
    lines = [HEAD] + [",".join(map(str, (0.12 * (k + 1), k + 1) + tuple(r))) for k, r in enumerate(rows)]
    path.write_text("\n".join(lines) + "\n")
    if meta is not None:
        path.with_suffix(".json").write_text(json.dumps(meta))
    if timing is not None:
        (path.parent / "t.csv").write_text("cycle,solve_time\n" + "".join(f"{k + 1},{t}\n" for k, t in enumerate(timing)))
    return path


# CA50: target 5 for 4 cycles, then a step to 9 (from 5 = +4 CAD) for 6 cycles.
CA50_REF = [5.0] * 4 + [9.0] * 6
CA50 = [5.0, 5.0, 5.0, 5.0, 7.0, 9.8, 9.4, 9.1, 9.0, 9.0]
IMEP_REF = [600.0] * 10
IMEP = [550.0, 580.0, 596.0, 601.0, 600.0, 600.0, 600.0, 600.0, 600.0, 600.0]


@pytest.fixture
def run_csv(tmp_path):
    rows = [(CA50_REF[k], IMEP_REF[k], CA50_REF[k], 590.0 if k < 2 else 600.0, CA50[k], IMEP[k],
             20.0 if k in (3, 4) else 35.0, 24.0 if k == 4 else 18.0, 4 if k == 2 else 0, int(k == 7))
            for k in range(10)]
    meta = {"order": "jacobi", "scenario": {"name": "hand"}, "fmus": {"controller": {"modelName": "PSSC"}},
            "bounds": {"SOI_min": 20.0, "SOI_max": 60.0, "FQ_min": 15.0, "FQ_max": 24.0},
            "files": {"timing": "t.csv"}}
    return write_run(tmp_path / "run.csv", rows, meta, timing=[1e-4, 2e-4, 3e-4, 4e-4, 1e-3])


def test_errors_steps_and_segments(run_csv):
    m = metrics.compute(run_csv)
    assert (m["cycles"], m["order"], m["scenario"], m["controller"]) == (10, "jacobi", "hand", "PSSC")
    c = m["outputs"]["CA50"]
    e = np.array(CA50) - np.array(CA50_REF)
    assert c["mae"] == pytest.approx(np.mean(np.abs(e))) and c["rms"] == pytest.approx(np.sqrt(np.mean(e ** 2)))
    assert c["max_abs"] == pytest.approx(2.0)
    assert c["mae_adm"] == pytest.approx(c["mae"])            # CA50_adm = target
    # one step (the first segment starts where y starts): 5 -> 9 at cycle 5, overshoot 0.8 of 4 CAD = 20 %,
    # band max(5 % of 4, 0.25) = 0.25: outside at cycles 5, 6, 7 (9.4 - 9 = 0.4), inside from cycle 8
    assert [(s["cycle"], s["from"], s["to"]) for s in c["steps"]] == [(5, 5.0, 9.0)]
    assert c["steps"][0]["overshoot_pct"] == pytest.approx(20.0) and c["max_overshoot_pct"] == pytest.approx(20.0)
    assert c["steps"][0]["settling_cycles"] == 3 and c["steps"][0]["band"] == pytest.approx(0.25)
    # segments: steady-state error over the last third (at least one cycle, at most 10)
    s0, s1 = c["segments"]
    assert (s0["cycle"], s0["end_cycle"], s1["cycle"], s1["end_cycle"]) == (1, 4, 5, 10)
    assert s0["ss_error"] == pytest.approx(0.0) and s1["ss_error"] == pytest.approx(0.0)  # last 2 of 6 cycles
    assert s1["mae"] == pytest.approx(np.mean(np.abs(e[4:])))
    # IMEP: the first measured value (550) is 50 kPa off the first target: a step from 550 to 600
    i = m["outputs"]["IMEP"]
    assert [(s["cycle"], s["from"], s["to"]) for s in i["steps"]] == [(1, 550.0, 600.0)]
    assert i["steps"][0]["overshoot_pct"] == pytest.approx(2.0)  # 601 is 1 kPa beyond, 2 % of 50
    assert i["steps"][0]["settling_cycles"] == 2                  # band 5 kPa: inside from cycle 3 (596)
    assert i["segments"][0]["ss_error"] == pytest.approx(0.0)      # last 3 of 10 cycles
    assert i["segments"][0]["adm_end"] == 600.0
    assert i["mae_adm"] == pytest.approx(np.mean(np.abs(np.array(IMEP) - ([590.0] * 2 + [600.0] * 8))))


def test_saturation_status_misfires_and_solve_time(run_csv):
    m = metrics.compute(run_csv)
    assert m["saturated_cycles"] == {"SOI": 2, "FQ": 1, "any": 2}  # SOI at 20 in cycles 4, 5; FQ at 24 in 5
    assert m["status_counts"] == {"0": 9, "4": 1} and m["misfires"] == 1
    st = m["solve_time"]
    assert (st["mean"], st["median"], st["max"]) == pytest.approx((4e-4, 3e-4, 1e-3))
    assert st["p95"] == pytest.approx(np.percentile([1e-4, 2e-4, 3e-4, 4e-4, 1e-3], 95))
    # bounds given explicitly win over the metadata's; no bound, no saturation
    assert metrics.compute(run_csv, bounds={"FQ_max": 18.0})["saturated_cycles"] == {"SOI": 0, "FQ": 9, "any": 9}
    text = metrics.format_table(m)
    assert "CA50  MAE" in text and "1 of 1 steps settled (slowest 3 cycles)" in text
    assert "saturated inputs: SOI 2, FQ 1 cycles" in text and "solve time: median 300 us" in text


def test_without_metadata_or_optional_columns(tmp_path):
    csv = tmp_path / "bare.csv"
    csv.write_text("time,cycle,CA50_ref,IMEP_ref,CA50,IMEP,SOI,FQ\n"
                   + "".join(f"{0.12 * k},{k},7.0,600.0,7.0,{600.0 + (3.0 if k == 2 else 0.0)},20.0,15.0\n"
                             for k in range(1, 7)))
    m = metrics.compute(csv)
    assert m["order"] is None and m["controller"] is None and "solve_time" not in m
    assert "status_counts" not in m and "misfires" not in m and "mae_adm" not in m["outputs"]["CA50"]
    assert m["saturated_cycles"] == {"SOI": 0, "FQ": 0, "any": 0}
    assert m["outputs"]["CA50"]["steps"] == [] and m["outputs"]["CA50"]["max_overshoot_pct"] == 0.0
    assert m["outputs"]["IMEP"]["max_abs"] == 3.0 and m["outputs"]["IMEP"]["steps"] == []  # 600 = first target


def test_a_step_that_never_settles_and_a_step_down(tmp_path):
    # IMEP steps down 600 -> 500 at cycle 3 and ends outside the band; overshoot counts below the target
    imep = [600.0, 600.0, 560.0, 490.0, 520.0, 512.0]
    csv = tmp_path / "r.csv"
    csv.write_text("time,cycle,CA50_ref,IMEP_ref,CA50,IMEP,SOI,FQ\n" + "".join(
        f"{0.12 * k},{k},7.0,{600.0 if k < 3 else 500.0},7.0,{imep[k - 1]},30.0,18.0\n" for k in range(1, 7)))
    (step,) = metrics.compute(csv)["outputs"]["IMEP"]["steps"]
    assert (step["cycle"], step["from"], step["to"]) == (3, 600.0, 500.0)
    assert step["overshoot_pct"] == pytest.approx(10.0) and step["settling_cycles"] is None
    assert step["band"] == pytest.approx(5.0)


def _batch_output_metrics(data, name):
    """The output metrics of the module docstring, computed on whole columns (the streaming's oracle)."""
    y, r = data[name], data[f"{name}_ref"]
    e, adm = y - r, data.get(f"{name}_adm")
    out = {"mae": np.mean(np.abs(e)), "rms": np.sqrt(np.mean(e ** 2)), "max_abs": np.max(np.abs(e))}
    if adm is not None:
        out.update(mae_adm=np.mean(np.abs(y - adm)), rms_adm=np.sqrt(np.mean((y - adm) ** 2)))
    change = np.flatnonzero(np.diff(r) != 0) + 1
    steps, segs = [], []
    for i, (s, t) in enumerate(zip(np.r_[0, change], np.r_[change, len(r)])):
        n_tail = max(1, min(10, (t - s) // 3))
        seg = {"cycle": s + 1, "end_cycle": t, "target": r[s], "ss_error": np.mean(e[t - n_tail:t]),
               "mae": np.mean(np.abs(e[s:t]))}
        if adm is not None:
            seg.update(adm_end=adm[t - 1], ss_error_adm=np.mean(y[t - n_tail:t] - adm[t - n_tail:t]))
        segs.append(seg)
        before = r[s - 1] if i > 0 else y[0]
        if i > 0 or abs(r[s] - before) > metrics.SETTLE_ABS[name]:
            delta = r[s] - before
            band = max(0.05 * abs(delta), metrics.SETTLE_ABS[name])
            inside = np.abs(y[s:t] - r[s]) <= band
            outside = np.flatnonzero(~inside)
            steps.append({"cycle": s + 1, "from": before, "to": r[s],
                          "overshoot_pct": max(0.0, np.max((y[s:t] - r[s]) * np.sign(delta))) / abs(delta) * 100,
                          "settling_cycles": (int(outside[-1] + 1) if outside.size else 0) if inside[-1] else None,
                          "band": band})
    out.update(steps=steps, segments=segs, max_overshoot_pct=max((st["overshoot_pct"] for st in steps), default=0.0))
    return out


def _assert_close(got, want, where="metrics"):
    """Equal structure (keys, lengths, None), numbers within 1e-12."""
    if isinstance(want, dict):
        assert list(got) == list(want), where
        for k in want:
            _assert_close(got[k], want[k], f"{where}.{k}")
    elif isinstance(want, list):
        assert len(got) == len(want), where
        for i, (g, w) in enumerate(zip(got, want)):
            _assert_close(g, w, f"{where}[{i}]")
    elif want is None:
        assert got is None, where
    else:
        assert got == pytest.approx(float(want), rel=1e-12, abs=1e-12), where


def _noisy_run(path, n, seed=3):
    """A result CSV of n cycles: targets that change every 1 to 60 cycles, noisy outputs that
    overshoot and settle, an admissible reference, saturation, status codes, misfires, solve times."""
    rng = np.random.default_rng(seed)
    seg_len = rng.integers(1, 60, n)
    ca_ref = np.repeat(rng.choice([5.0, 7.0, 9.0], n), seg_len)[:n]
    im_ref = np.repeat(rng.uniform(450, 700, n).round(), seg_len[::-1])[:n]
    cols = {"CA50_ref": ca_ref, "IMEP_ref": im_ref, "CA50_adm": np.clip(ca_ref, 5.5, 8.5),
            "IMEP_adm": np.minimum(im_ref, 650.0), "CA50": ca_ref + rng.normal(0, 0.4, n),
            "IMEP": im_ref + rng.normal(0, 8.0, n), "SOI": rng.choice([20.0, 35.0, 60.0], n),
            "FQ": rng.choice([15.0, 18.0, 24.0], n), "status": rng.choice([0, 0, 0, 4, 8], n),
            "misfire": rng.random(n) < 0.01}
    write_columns(path, **cols)
    (path.parent / "t.csv").write_text("cycle,solve_time\n" + "".join(
        f"{k + 1},{float(t)!r}\n" for k, t in enumerate(rng.lognormal(np.log(2e-4), 0.3, n))))
    path.with_suffix(".json").write_text(json.dumps({"bounds": {"SOI_min": 20.0, "SOI_max": 60.0, "FQ_min": 15.0,
                                                                "FQ_max": 24.0}, "files": {"timing": "t.csv"}}))
    return path


@pytest.mark.parametrize("chunk_rows", [1, 7, 1024, 4096])
def test_streamed_metrics_equal_the_batch_metrics_of_the_whole_columns(tmp_path, monkeypatch, chunk_rows):
    """Chunks of any size (the segments, tails and steps cross chunk borders) give the metrics of the
    whole columns: counts and step/segment structure exactly, sums to 1e-12, solve-time quantiles to
    the histogram's 0.1 %."""
    csv = _noisy_run(tmp_path / "r.csv", 3000)
    monkeypatch.setattr(metrics, "CHUNK_ROWS", chunk_rows)
    m = metrics.compute(csv)
    raw = np.loadtxt(csv, delimiter=",", skiprows=1)
    data = dict(zip(csv.read_text().splitlines()[0].split(","), raw.T))
    for name in metrics.OUTPUTS:
        _assert_close(m["outputs"][name], _batch_output_metrics(data, name))
    assert len(m["outputs"]["CA50"]["steps"]) > 50 and m["cycles"] == 3000
    soi, fq = data["SOI"], data["FQ"]
    at_soi, at_fq = (soi == 20.0) | (soi == 60.0), (fq == 15.0) | (fq == 24.0)
    assert m["saturated_cycles"] == {"SOI": int(at_soi.sum()), "FQ": int(at_fq.sum()), "any": int((at_soi | at_fq).sum())}
    codes, counts = np.unique(data["status"].astype(int), return_counts=True)
    assert m["status_counts"] == {str(c): int(n) for c, n in zip(codes, counts)}
    assert m["misfires"] == int(data["misfire"].sum())
    st = np.loadtxt(tmp_path / "t.csv", delimiter=",", skiprows=1)[:, 1]
    assert (m["solve_time"]["mean"], m["solve_time"]["max"]) == pytest.approx((st.mean(), st.max()), rel=1e-12)
    assert m["solve_time"]["median"] == pytest.approx(np.median(st), rel=1e-3)
    assert m["solve_time"]["p95"] == pytest.approx(np.percentile(st, 95), rel=1e-3)


def test_a_csv_without_rows_has_no_metrics(tmp_path):
    csv = tmp_path / "empty.csv"
    csv.write_text("time,cycle,CA50_ref,IMEP_ref,CA50,IMEP,SOI,FQ\n")
    with pytest.raises(ValueError, match="no cycles"):
        metrics.compute(csv)


def test_format_table_exact_text():
    """The terminal summary, character for character: units per output, settled steps, the slowest,
    saturation and status counts, solve times in us (values chosen so that every digit counts)."""
    def out(mae, rms, over, settles):
        return {"mae": mae, "rms": rms, "max_overshoot_pct": over,
                "steps": [{"settling_cycles": c} for c in settles]}
    m = {"outputs": {"CA50": out(0.1234, 0.5, 12.34, [3, None, 7]), "IMEP": out(5.0, 6.25, 0.0, [None])},
         "saturated_cycles": {"SOI": 2, "FQ": 11, "any": 12}, "status_counts": {"0": 90, "4": 10},
         "solve_time": {"median": 0.9, "p95": 1.8, "max": 2.0, "mean": 1.0}}
    assert metrics.format_table(m) == (
        "  CA50  MAE 0.123 CAD, RMS 0.5 CAD, max overshoot 12.3 % of the step, 2 of 3 steps settled (slowest 7 cycles)\n"
        "  IMEP  MAE 5 kPa, RMS 6.25 kPa, max overshoot 0.0 % of the step, 0 of 1 steps settled (slowest - cycles)\n"
        "  saturated inputs: SOI 2, FQ 11 cycles; status counts {'0': 90, '4': 10}\n"
        "  solve time: median 900000 us, p95 1800000 us, max 2000000 us")
    del m["solve_time"], m["status_counts"]
    assert metrics.format_table(m).splitlines()[-1] == "  saturated inputs: SOI 2, FQ 11 cycles; status counts {}"


def write_columns(path, **cols):
    """A result CSV from named columns of equal length (a cycle column 1..n added)."""
    n = len(next(iter(cols.values())))
    cols = {"cycle": list(range(1, n + 1)), **cols}
    path.write_text(",".join(cols) + "\n" + "".join(",".join(repr(float(c[k])) for c in cols.values()) + "\n"
                                                    for k in range(n)))
    return path


def test_step_edges_band_and_settling(tmp_path):
    """Edges of the step metrics: the band is 5 % of a large step, |y - target| = band counts as inside,
    a step that is inside from its first cycle settles in 0 cycles, a step of exactly 1 keeps its
    overshoot, and a step is measured within its own segment only."""
    # CA50: 5 (2 cycles) -> 15 (+10 CAD: band 0.5, y exactly 0.5 off at the end: settled) ->
    #       16 (+1 CAD, 20 % overshoot) -> 16.1 (inside from the start: 0 cycles) ; IMEP constant
    ca50_ref = [5, 5, 15, 15, 15, 16, 16, 16, 16.1, 16.1]
    ca50 = [5, 5, 12, 15.6, 15.5, 16.2, 16, 16, 16.1, 16.1]
    csv = write_columns(tmp_path / "r.csv", CA50_ref=ca50_ref, IMEP_ref=[600] * 10, CA50=ca50, IMEP=[600] * 10,
                        SOI=[30] * 10, FQ=[18] * 10)
    steps = metrics.compute(csv)["outputs"]["CA50"]["steps"]
    assert [(s["cycle"], s["from"], s["to"]) for s in steps] == [(3, 5.0, 15.0), (6, 15.0, 16.0), (9, 16.0, 16.1)]
    big, one, tiny = steps
    assert big["band"] == pytest.approx(0.5) and big["settling_cycles"] == 2 and big["overshoot_pct"] == pytest.approx(6.0)
    assert one["overshoot_pct"] == pytest.approx(20.0) and one["settling_cycles"] == 0
    assert tiny["settling_cycles"] == 0 and tiny["overshoot_pct"] == 0.0 and tiny["band"] == 0.25


def test_step_that_leaves_the_band_in_its_last_cycle_is_not_settled(tmp_path):
    csv = write_columns(tmp_path / "r.csv", CA50_ref=[5, 9, 9, 9, 9, 7, 7], IMEP_ref=[600] * 7,
                        CA50=[5, 9, 9, 9, 10, 7, 7], IMEP=[600] * 7, SOI=[30] * 7, FQ=[18] * 7)
    first = metrics.compute(csv)["outputs"]["CA50"]["steps"][0]
    assert first["cycle"] == 2 and first["settling_cycles"] is None  # the segment ends outside the band


def test_first_segment_and_previous_targets(tmp_path):
    """The first segment is a step only if the first measured value is MORE than the settling band
    (0.25 CAD) off; later steps start at the previous segment's target, even after a 1-cycle segment,
    and even when smaller than the band."""
    ca50_ref = [7, 7, 8, 9, 9, 9.1, 9.1]
    ca50 = [6.75, 7, 8, 9, 9, 9.1, 9.1]     # 6.75: exactly 0.25 off
    csv = write_columns(tmp_path / "r.csv", CA50_ref=ca50_ref, IMEP_ref=[600] * 7, CA50=ca50, IMEP=[600] * 7,
                        SOI=[30] * 7, FQ=[18] * 7)
    steps = metrics.compute(csv)["outputs"]["CA50"]["steps"]
    assert [(s["cycle"], s["from"], s["to"]) for s in steps] == [(3, 7.0, 8.0), (4, 8.0, 9.0), (6, 9.0, 9.1)]
    csv = write_columns(tmp_path / "small.csv", CA50_ref=[7, 7, 7.1, 7.1], IMEP_ref=[600] * 4, CA50=[7, 7, 7.1, 7.1],
                        IMEP=[600] * 4, SOI=[30] * 4, FQ=[18] * 4)
    steps = metrics.compute(csv)["outputs"]["CA50"]["steps"]      # the second segment's 0.1 CAD step
    assert [(s["cycle"], s["from"], s["to"]) for s in steps] == [(3, 7.0, 7.1)]


def test_segment_tails_and_admissible_metrics(tmp_path):
    """ss_error: the mean over the last third of a segment, at least 1 and at most 10 cycles; the same
    against the admissible reference; adm_end is its last value; rms_adm."""
    n = 2 + 6 + 36
    ref = [10.0] * 2 + [20.0] * 6 + [30.0] * 36
    y = ([10.0, 13.0] + [20.0] * 4 + [22.0, 26.0] + [30.0] * 25 + [35.0] + [31.0] * 10)
    adm = [10.0] * 2 + [20.0] * 5 + [21.0] + [29.0] * 36
    csv = write_columns(tmp_path / "r.csv", CA50_ref=[7] * n, IMEP_ref=ref, IMEP_adm=adm, CA50=[7] * n, IMEP=y,
                        SOI=[30] * n, FQ=[18] * n)
    o = metrics.compute(csv)["outputs"]["IMEP"]
    s0, s1, s2 = o["segments"]
    assert [s["target"] for s in o["segments"]] == [10.0, 20.0, 30.0]
    assert s0["ss_error"] == pytest.approx(3.0)                  # 2 cycles: the last one only
    assert s1["ss_error"] == pytest.approx((2.0 + 6.0) / 2)       # 6 cycles: the last 2
    assert s2["ss_error"] == pytest.approx(1.0)                   # 36 cycles: the last 10 (35 is 11th)
    assert (s0["adm_end"], s1["adm_end"], s2["adm_end"]) == (10.0, 21.0, 29.0)
    assert s1["ss_error_adm"] == pytest.approx((2.0 + 5.0) / 2) and s2["ss_error_adm"] == pytest.approx(2.0)
    ea = np.array(y) - np.array(adm)
    assert o["rms_adm"] == pytest.approx(np.sqrt(np.mean(ea ** 2)))
    assert o["mae_adm"] == pytest.approx(np.mean(np.abs(ea)))


def test_csv_path_saturation_at_the_tolerance_and_misfire_count(tmp_path):
    csv = write_columns(tmp_path / "r.csv", CA50_ref=[7] * 4, IMEP_ref=[600] * 4, CA50=[7] * 4, IMEP=[600] * 4,
                        SOI=[1e-6, 2e-6, 30, 30], FQ=[18] * 4, status=[0, 0, 8, 8], misfire=[1, 0, 1, 0])
    m = metrics.compute(csv, bounds={"SOI_min": 0.0})
    assert m["csv"] == str(csv) and m["cycles"] == 4
    assert m["saturated_cycles"] == {"SOI": 1, "FQ": 0, "any": 1}   # |SOI - 0| = 1e-6 is at the bound
    assert m["status_counts"] == {"0": 2, "8": 2} and m["misfires"] == 2


def test_offset_note_explains_the_steady_offsets_of_a_controller_without_a_disturbance_estimate():
    """The reference fig2 run of the paper's PSSC: its steady offsets named per output and segment, the cause
    and the PSSC+ as the remedy; no note for an offset-free controller or one without that parameter."""
    from pathlib import Path

    m = metrics.compute(Path(__file__).resolve().parents[1] / "models" / "reference" / "fig2" / "PSSC" / "PSSC.csv")
    note = metrics.offset_note(m, False)
    assert note.startswith("note: steady offsets on targets the controller deems reachable: CA50 -0.36 (cycles "
                           "1-25), -0.13 (cycles 26-50) CAD; IMEP -4.30 (cycles 51-75) kPa."), note
    assert "no disturbance estimate" in note and "--controller PSSC+" in note
    assert metrics.offset_note(m, True) == "" and metrics.offset_note(m, None) == ""


def test_run_offset_free_is_the_value_set_for_the_run_else_the_fmus_start_value(tmp_path, built):
    meta = tmp_path / "run.json"
    for recorded, expected in (({"offset_free": True}, True), ({"offset_free": "false"}, False), ({}, False)):
        meta.write_text(json.dumps({"parameters": {"controller": recorded}}))
        assert metrics.run_offset_free(meta, built("PSSC")) is expected            # PSSC's start: false
    meta.write_text(json.dumps({"parameters": {"controller": {}}}))
    assert metrics.run_offset_free(meta, built("PSSCplus")) is True
