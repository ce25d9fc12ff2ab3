"""The master's cycle loop row by row (cosim/loop/master.py), with two small C FMUs (tests/cfmu.py, built once).

``LoopPlant`` and ``LoopCtrl`` have every optional port of the contracts
(plant: T_soc, P_soc, SOC, misfire; controller: the admissible references,
the estimates, status, solve_time and three cycles of reference preview) and
simple arithmetic in which every input shows in some output, so the master's
CSV can be compared with the loop written out here by hand (:func:`_reference`),
for both step orders, through a map that scales and offsets. ``fail_at`` and
``fail_mode`` make either FMU fail at a cycle (1: discard, 2: NaN, 3: inf on
a coupled output) or at initialization (4: an error logged, 5: a NaN output).
The minimal twins have only the required ports. Few cycles: the whole file
runs in well under two seconds once the FMUs are built.
"""
from __future__ import annotations

import csv
import io
import json
import math
import re

import pytest

from cfmu import Var, build_fmu, compiler
from cosim.fmi import heartbeat
from cosim.loop import master
from cosim.loop import progress as progress_line
from cosim.loop.results import ResultWriter
from cosim.fmi.fmu_io import FMUError
from cosim.loop.scenario import Link, Scenario

pytestmark = pytest.mark.skipif(compiler() is None, reason="needs a C compiler (tests/cfmu.py)")

P = 3  # preview cycles the controller has
PLANT_VARS = [
    Var("SOI", "input", start=30.0, unit="CAD"), Var("FQ", "input", start=18.0, unit="mg"),
    Var("CA50", "output", unit="CAD"), Var("IMEP", "output", unit="kPa"), Var("T_soc", "output", unit="K"),
    Var("P_soc", "output", unit="kPa"), Var("SOC", "output", unit="CAD"), Var("misfire", "output", "Boolean"),
    Var("N_e", "parameter", start=1000.0, unit="rpm", variability="fixed"),
    Var("fail_at", "parameter", "Integer"), Var("fail_mode", "parameter", "Integer"),
]
# v[11]: the cycle counter, v[12]: 1 if the next fmi2SetReal fails (fail_mode 6: the inputs of cycle fail_at)
PLANT_OUT = """
    v[2] = 0.5 * v[0] - 5.0 + 0.1 * v[11]; v[3] = 30.0 * v[1] + v[11]; v[4] = 400.0 + v[0] + 100.0 * T;
    v[5] = 1000.0 + v[1] + 10.0 * H; v[6] = -v[0] / 10.0; v[7] = v[1] < 17.0;
    v[12] = v[10] == 6 && v[11] + 1.0 == v[9];
"""
#: an FMI 2.0 log message with status fatal (4), as in fmi2CallbackLogger
FATAL = ('if (inst->logger) ((void (*)(void *, const char *, int, const char *, const char *, ...))inst->logger)'
         '(inst->env, inst->name, 4, "fatal", "%s", "fail_mode 7 fatal");')


def init_faults(mode: str, flag: str, nan_at_8: str, nan_at_5: str) -> str:
    """The C of a test FMU's fmi2ExitInitializationMode faults: fail_mode (``mode``) 4 refuses, 7 logs fatal,
    8 and 5 make the output ``nan_at_8`` / ``nan_at_5`` NaN, 9 sets the set-fails ``flag`` to an illegal 2."""
    return f"""
    if ({mode} == 4) log_error(inst, "fail_mode 4 refused");
    if ({mode} == 7) {{ {FATAL} }}
    if ({mode} == 8) {nan_at_8} = NAN;
    if ({mode} == 9) {flag} = 2.0;
    if ({mode} == 5) {nan_at_5} = NAN;
"""


PLANT_INIT = PLANT_OUT.replace("T", "0.0").replace("H", "0.0") + init_faults("v[10]", "v[12]", "v[4]", "v[2]")
PLANT_STEP = """
    v[11] += 1.0;
    if (v[11] == v[9] && v[10] == 1) { log_error(inst, "plant refuses this cycle"); return 2; }
""" + PLANT_OUT.replace("T", "t").replace("H", "h") + """
    if (v[11] == v[9] && v[10] == 2) v[2] = NAN;
    if (v[11] == v[9] && v[10] == 3) v[3] = INFINITY;
    return 0;
"""
CTRL_VARS = (
    [Var(n, "input", unit=u) for n, u in (("CA50", "CAD"), ("IMEP", "kPa"), ("CA50_ref", "CAD"), ("IMEP_ref", "kPa"))]
    + [Var(f"{base}[{j}]", "input", unit=u) for base, u in (("CA50_ref_preview", "CAD"), ("IMEP_ref_preview", "kPa"))
       for j in range(1, P + 1)]
    + [Var("SOI", "output", start=30.0, unit="CAD"), Var("FQ", "output", start=18.0, unit="mg"),
       Var("CA50_adm", "output", unit="CAD"), Var("IMEP_adm", "output", unit="kPa"),
       Var("T_soc_est", "output", unit="K"), Var("P_soc_est", "output", unit="kPa"),
       Var("status", "output", "Integer"), Var("solve_time", "output", unit="s"),
       Var("fail_at", "parameter", "Integer"), Var("fail_mode", "parameter", "Integer"),
       Var("SOI_min", "parameter", start=20.0, unit="CAD"), Var("FQ_max", "parameter", start=24.0, unit="mg")]
)
# v[0..3] CA50, IMEP, CA50_ref, IMEP_ref; v[4..6], v[7..9] the previews; v[10..17] the outputs; v[22]: counter;
# v[23]: 1 if the next fmi2SetReal fails
CTRL_INIT = """
    v[12] = 1.5; v[13] = 500.0; v[14] = 1.0; v[15] = 2.0; v[16] = 0.0; v[17] = 0.0;
    v[23] = v[19] == 6 && v[18] == 1.0;
""" + init_faults("v[19]", "v[23]", "v[12]", "v[10]")
CTRL_STEP = """
    v[22] += 1.0;
    if (v[22] == v[18] && v[19] == 1) { log_error(inst, "controller refuses this cycle"); return 2; }
    v[10] = 20.0 + 0.5 * v[0] + v[2]; v[11] = v[3] / 40.0 + v[1] / 1000.0;
    v[12] = v[2] + 0.1 * v[4] + 0.01 * v[5] + 0.001 * v[6]; v[13] = v[3] + 0.1 * v[7] + 0.01 * v[8] + 0.001 * v[9];
    v[14] = v[0] + 1000.0 * v[22]; v[15] = 2.0 * v[1] + 100.0 * t + h; v[16] = fmod(v[22], 7.0);
    v[17] = 0.25 * v[22]; v[23] = v[19] == 6 && v[22] + 1.0 == v[18];
    if (v[22] == v[18] && v[19] == 2) v[10] = NAN;
    if (v[22] == v[18] && v[19] == 3) v[11] = INFINITY;
    return 0;
"""
MIN_PLANT_STEP = "v[2] = 0.5 * v[0] - 5.0; v[3] = 30.0 * v[1]; return 0;"
MID_PLANT_STEP = MIN_PLANT_STEP.replace("return 0;", "v[4] = 400.0 + v[0]; return 0;")  # + T_soc, no misfire
MIN_CTRL_STEP = "v[4] = 20.0 + 0.5 * v[0] + v[2]; v[5] = v[3] / 40.0 + v[1] / 1000.0; return 0;"
# the admissible references and solve_time, no estimates, no status: v[4], v[5] SOI, FQ; v[6], v[7] *_adm; v[8]
MID_CTRL_VARS = CTRL_VARS[:4] + CTRL_VARS[4 + 2 * P:8 + 2 * P] + [CTRL_VARS[11 + 2 * P]]
MID_CTRL_STEP = MIN_CTRL_STEP.replace("return 0;", "v[6] = v[2] + 0.5; v[7] = v[3] - 1.0; v[8] = 2.0 + t; return 0;")


def _patched(source: str) -> str:
    """cfmu's C source with an fmi2SetReal/Integer/Boolean that returns error while the last slot is set (and an
    fmi2ExitInitializationMode that returns discard if it is 2), and an error logged at instantiation if the
    environment variable LOOP_FMU_LOG_AT_INSTANTIATION is set."""
    ok = "i->v[vr[k]] = (double)value[k]; } return fmi2OK; }"
    logger = "inst->env = cb->componentEnvironment; }"
    exit_init = "model_init(i, i->v); return fmi2OK; }"
    assert ok in source and logger in source and exit_init in source
    source = source.replace(exit_init, "model_init(i, i->v); return i->v[NSLOTS - 1] == 2 ? fmi2Discard : fmi2OK; }")
    return source.replace(ok, "i->v[vr[k]] = (double)value[k]; } return i->v[NSLOTS - 1] != 0 ? fmi2Error : fmi2OK; }") \
        .replace(logger, logger + ' if (inst && inst->logger && getenv("LOOP_FMU_LOG_AT_INSTANTIATION")) '
                                  'log_error(inst, "logged at instantiation");')


# targets change every cycle (so that a target of the wrong cycle shows), the last held from cycle 5
SCENARIO = Scenario("loop", 6, {"CA50": [(1, 1.0), (2, 2.0), (3, 3.0), (4, 4.0), (5, 6.0)],
                                "IMEP": [(1, 600.0), (2, 620.0), (3, 650.0), (4, 690.0), (5, 700.0)]})


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    import cfmu

    out = tmp_path_factory.mktemp("loop_fmus")
    source = cfmu.c_source
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(cfmu, "c_source", lambda *args, **kwargs: _patched(source(*args, **kwargs)))
        loop = {"plant": build_fmu(out, "LoopPlant", PLANT_VARS, init=PLANT_INIT, step=PLANT_STEP, extra_slots=2),
                "ctrl": build_fmu(out, "LoopCtrl", CTRL_VARS, init=CTRL_INIT, step=CTRL_STEP, extra_slots=2)}
    return {
        **loop,
        "mid_ctrl": build_fmu(out, "MidCtrl", MID_CTRL_VARS, step=MID_CTRL_STEP),
        "mid_plant": build_fmu(out, "MidPlant", PLANT_VARS[:5], step=MID_PLANT_STEP),
        "int_ctrl": build_fmu(out, "IntCtrl", [CTRL_VARS[0], CTRL_VARS[1], Var("CA50_ref", "input", "Integer"),
                                               CTRL_VARS[3], *CTRL_VARS[4 + 2 * P:6 + 2 * P]], step=MIN_CTRL_STEP),
        "min_plant": build_fmu(out, "MinPlant", PLANT_VARS[:4], step=MIN_PLANT_STEP),
        "min_ctrl": build_fmu(out, "MinCtrl", CTRL_VARS[:4] + CTRL_VARS[4 + 2 * P:6 + 2 * P], step=MIN_CTRL_STEP),
    }


def _reference(order: str, cycles: int, plant_links=None, ctrl_links=None, t0: float = 0.0, h: float = 0.12):
    """The loop of cosim/loop/master.py's docstring written out for LoopPlant and LoopCtrl: (rows, solve times).

    Rows in contract units: cycle, CA50_ref, IMEP_ref, CA50_adm, IMEP_adm, CA50, IMEP, SOI, FQ, T_soc_est,
    P_soc_est, T_soc, P_soc, SOC, status, misfire. ``*_links``: contract name -> Link (a map's scale, offset)."""
    pl, cl = plant_links or {}, ctrl_links or {}

    def to_fmu(links, name, x):
        return links.get(name, Link(name)).to_fmu(x)

    def to_contract(links, name, x):
        return links.get(name, Link(name)).to_contract(x)

    r = {n: [SCENARIO.target(n, k) for k in range(1, cycles + P + 2)] for n in ("CA50", "IMEP")}
    k_plant = k_ctrl = 0

    def plant(soi, fq, t=0.0, h=0.0):  # FMU units in and out
        return [0.5 * soi - 5.0 + 0.1 * k_plant, 30.0 * fq + k_plant, 400.0 + soi + 100.0 * t,
                1000.0 + fq + 10.0 * h, -soi / 10.0, fq < 17.0]

    def read_plant(fmu_y):
        names = ("CA50", "IMEP", "T_soc", "P_soc", "SOC")
        return [to_contract(pl, n, v) for n, v in zip(names, fmu_y)] + [fmu_y[5]]

    def ctrl(ins, t, h):  # FMU units: CA50, IMEP, CA50_ref, IMEP_ref, 3 + 3 previews
        ca, im, rca, rim, p1, p2, p3, q1, q2, q3 = ins
        return [20.0 + 0.5 * ca + rca, rim / 40.0 + im / 1000.0, rca + 0.1 * p1 + 0.01 * p2 + 0.001 * p3,
                rim + 0.1 * q1 + 0.01 * q2 + 0.001 * q3, ca + 1000.0 * k_ctrl, 2.0 * im + 100.0 * t + h,
                math.fmod(k_ctrl, 7.0), 0.25 * k_ctrl]

    def read_ctrl(fmu_c):
        names = ("SOI", "FQ", "CA50_adm", "IMEP_adm", "T_soc_est", "P_soc_est")
        return [to_contract(cl, n, v) for n, v in zip(names, fmu_c)] + fmu_c[6:]

    def ctrl_inputs(y, k):
        names = ["CA50", "IMEP", "CA50_ref", "IMEP_ref"] + [f"{b}[{j}]" for b in ("CA50_ref_preview",
                                                                                  "IMEP_ref_preview")
                                                            for j in range(1, P + 1)]
        values = [y[0], y[1], r["CA50"][k], r["IMEP"][k]] + r["CA50"][k + 1:k + 1 + P] + r["IMEP"][k + 1:k + 1 + P]
        return [to_fmu(cl, n, x) for n, x in zip(names, values)]

    c = read_ctrl([30.0, 18.0, 1.5, 500.0, 1.0, 2.0, 0.0, 0.0])
    u = [to_fmu(pl, "SOI", c[0]), to_fmu(pl, "FQ", c[1])]
    y = read_plant(plant(*u))
    rows, solve = [], []
    for k in range(1, cycles + 1):
        u = [to_fmu(pl, "SOI", c[0]), to_fmu(pl, "FQ", c[1])]
        t = t0 + (k - 1) * h
        if order == "jacobi":
            ins = ctrl_inputs(y, k)
            k_plant += 1
            y = read_plant(plant(*u, t, h))
            k_ctrl += 1
            c_next = read_ctrl(ctrl(ins, t, h))
        else:
            k_plant += 1
            y = read_plant(plant(*u, t, h))
            k_ctrl += 1
            c_next = read_ctrl(ctrl(ctrl_inputs(y, k), t, h))
        rows.append([k, r["CA50"][k - 1], r["IMEP"][k - 1], c[2], c[3], y[0], y[1], c[0], c[1], c[4], c[5],
                     y[2], y[3], y[4], int(c[6]), bool(y[5])])
        c = c_next
        solve.append(c[7])
    return rows, solve


COLUMNS = ["time", "cycle", "CA50_ref", "IMEP_ref", "CA50_adm", "IMEP_adm", "CA50", "IMEP", "SOI", "FQ",
           "T_soc_est", "P_soc_est", "T_soc", "P_soc", "SOC", "status", "misfire"]


def _csv(path):
    with open(path, newline="") as f:
        header, *rows = list(csv.reader(f))
    return header, rows


def _check_rows(path, expected, h=0.12, t0=0.0):
    header, rows = _csv(path)
    assert header == COLUMNS
    assert len(rows) == len(expected)
    for k, (row, want) in enumerate(zip(rows, expected), start=1):
        assert float(row[0]) == pytest.approx(t0 + k * h, rel=1e-15)
        assert row[1] == str(k) and row[15] == str(want[14]) and row[16] == ("1" if want[15] else "0"), row
        assert [float(x) for x in row[2:15]] == pytest.approx(want[1:14], rel=1e-12), (k, row)


@pytest.mark.parametrize("order", ["gauss-seidel", "jacobi"])
def test_rows_are_the_loop_of_the_step_order(fmus, tmp_path, order):
    r = master.run(fmus["plant"], fmus["ctrl"], SCENARIO, tmp_path, order=order, progress=False)
    expected, solve = _reference(order, 6)
    _check_rows(r.csv, expected)
    assert r.ok and r.cycles_done == 6 and r.error is None and r.order == order
    assert r.columns == COLUMNS[1:] and r.scenario == "loop" and r.controller == "LoopCtrl" and r.plant == "LoopPlant"
    assert r.csv == tmp_path / "LoopCtrl.csv" and r.meta == tmp_path / "LoopCtrl.json"
    header, rows = _csv(tmp_path / "LoopCtrl_timing.csv")
    assert r.timing == tmp_path / "LoopCtrl_timing.csv"
    assert header == ["time", "cycle", "solve_time"] and [row[1] for row in rows] == ["1", "2", "3", "4", "5", "6"]
    assert [float(row[2]) for row in rows] == solve and [float(row[0]) for row in rows] == \
        pytest.approx([0.12 * k for k in range(1, 7)], rel=1e-15)
    assert 0 < r.loop_seconds <= r.seconds and 0 < r.loop_cpu_seconds


def test_rows_through_a_map_that_scales_and_offsets(fmus, tmp_path):
    """Each coupled signal through a linear map, both directions: the rows are the same loop in contract units."""
    pl = {"SOI": Link("SOI", 2.0, 1.0), "FQ": Link("FQ", 0.5), "CA50": Link("CA50", 4.0, -1.0),
          "IMEP": Link("IMEP", 0.1, 3.0), "T_soc": Link("T_soc", 1.0, 10.0)}
    cl = {"CA50": Link("CA50", 0.25), "IMEP_ref": Link("IMEP_ref", 2.0, 5.0), "SOI": Link("SOI", 1.0, 2.0),
          "FQ": Link("FQ", 3.0), "CA50_adm": Link("CA50_adm", 1.0, -4.0),
          "CA50_ref_preview[2]": Link("CA50_ref_preview[2]", 10.0)}
    for order in ("gauss-seidel", "jacobi"):
        r = master.run(fmus["plant"], fmus["ctrl"], SCENARIO, tmp_path / order, order=order,
                       cmap={"plant": pl, "controller": cl}, cycles=4)
        _check_rows(r.csv, _reference(order, 4, pl, cl)[0])
        meta = json.loads(r.meta.read_text())
        assert meta["initial"]["plant_inputs"] == {"SOI": 32.0, "FQ": 54.0}  # contract units: 30 + 2, 3 * 18


def test_a_status_and_a_misfire_a_map_makes_numbers_are_written_as_integers(fmus, tmp_path):
    """Through a scaling map the controller's status and the plant's misfire are Real: the row holds the status
    truncated to an integer and the misfire as 0/1, as for the FMUs' own Integer and Boolean."""
    as_real = {"status", "misfire"}
    plant = build_fmu(tmp_path / "p", "RealFlagPlant", [Var(v.name, v.causality, "Real", v.start, v.unit, v.variability)
                                                        if v.name in as_real else v for v in PLANT_VARS],
                      init=PLANT_INIT, step=PLANT_STEP, extra_slots=2)
    ctrl = build_fmu(tmp_path / "c", "RealStatusCtrl", [Var(v.name, v.causality, "Real") if v.name in as_real else v
                                                        for v in CTRL_VARS], init=CTRL_INIT, step=CTRL_STEP,
                     extra_slots=2)
    cmap = {"plant": {"misfire": Link("misfire", 3.0)}, "controller": {"status": Link("status", 0.5)}}
    plain = _csv(master.run(fmus["plant"], fmus["ctrl"], SCENARIO, tmp_path / "plain", cycles=6).csv)[1]
    mapped = _csv(master.run(plant, ctrl, SCENARIO, tmp_path / "mapped", cmap=cmap, cycles=6).csv)[1]
    assert [row[15] for row in mapped] == [str(int(0.5 * int(row[15]))) for row in plain]
    assert [row[16] for row in mapped] == [row[16] for row in plain] and {row[16] for row in plain} == {"0", "1"}
    assert [row[:15] for row in mapped] == [row[:15] for row in plain]


def test_minimal_fmus_give_the_required_columns_only(fmus, tmp_path):
    r = master.run(fmus["min_plant"], fmus["min_ctrl"], SCENARIO, tmp_path, stem="minimal")
    header, rows = _csv(tmp_path / "minimal.csv")
    assert header == ["time", "cycle", "CA50_ref", "IMEP_ref", "CA50", "IMEP", "SOI", "FQ"]
    assert r.timing is None and not (tmp_path / "minimal_timing.csv").exists()
    soi, fq, want = 30.0, 18.0, []
    for k in range(1, 7):
        ca, im = 0.5 * soi - 5.0, 30.0 * fq
        want.append([k, SCENARIO.target("CA50", k), SCENARIO.target("IMEP", k), ca, im, soi, fq])
        soi, fq = 20.0 + 0.5 * ca + SCENARIO.target("CA50", k + 1), SCENARIO.target("IMEP", k + 1) / 40.0 + im / 1000.0
    assert [float(x) for row in rows for x in row[1:]] == pytest.approx([x for row in want for x in row], rel=1e-12)
    meta = json.loads(r.meta.read_text())
    assert meta["bounds"] == {} and meta["files"] == {"csv": "minimal.csv", "timing": None}
    assert meta["initial"]["plant_outputs"] == {"CA50": 0.0, "IMEP": 0.0}  # no init code: the start values


def test_metadata(fmus, tmp_path):
    sc_file = tmp_path / "loop.toml"
    sc_file.write_text('name = "loop"\ndescription = "  the loop  "\ncycles = 3\nseed = 7\n[targets]\n'
                       'CA50 = [[1, 1.0], [3, 2.0]]\nIMEP = [[1, 600.0]]\n[plant]\nno_such = 1\n'
                       '[operating]\nPR = 20.0\nN_e = 1500.0\n')
    from cosim.loop.scenario import load_scenario

    sc = load_scenario(sc_file)
    r = master.run(fmus["plant"], fmus["ctrl"], sc, tmp_path / "out", overrides={"plant": {"fail_at": "9"},
                                                                                  "controller": {"SOI_min": "21.5"}})
    meta = json.loads(r.meta.read_text())
    assert list(meta) == ["scenario", "order", "loop_delay_cycles", "t0", "h", "N_e", "cycles", "cycles_done",
                          "completed", "error", "signal", "seed", "fmus", "parameters", "operating_not_applied",
                          "scenario_keys_not_applied", "warnings", "initial", "bounds", "columns", "files", "versions",
                          "platform", "created", "seconds"]
    from cosim.fmi.fmu_io import sha256

    assert meta["scenario"] == {"name": "loop", "path": str(sc_file), "sha256": sha256(sc_file),
                                "description": "the loop", "targets": {"CA50": [[1, 1.0], [3, 2.0]],
                                                                       "IMEP": [[1, 600.0]]}}
    assert (meta["order"], meta["loop_delay_cycles"], meta["t0"], meta["N_e"], meta["cycles"]) == \
        ("gauss-seidel", 1, 0.0, 1500.0, 3)
    assert meta["h"] == pytest.approx(0.08, rel=1e-15)
    assert (meta["cycles_done"], meta["completed"], meta["error"], meta["signal"], meta["seed"]) == \
        (3, True, None, None, 7)
    assert meta["fmus"]["plant"]["path"] == str(fmus["plant"]) and meta["fmus"]["controller"]["modelName"] == "LoopCtrl"
    assert meta["parameters"] == {"plant": {"N_e": 1500.0, "fail_at": 9},
                                  "controller": {"SOI_min": 21.5}, "plant_fixed": {}, "controller_fixed": {}}
    assert meta["operating_not_applied"] == ["PR", "seed"]
    assert meta["scenario_keys_not_applied"] == {"plant": ["no_such"]}
    assert meta["initial"] == {"plant_inputs": {"SOI": 30.0, "FQ": 18.0},
                               "plant_outputs": {"CA50": 10.0, "IMEP": 540.0, "T_soc": 430.0, "P_soc": 1018.0,
                                                 "SOC": -3.0, "misfire": False}}
    assert meta["bounds"] == {"SOI_min": 21.5, "FQ_max": 24.0}
    assert meta["columns"] == COLUMNS
    assert meta["files"] == {"csv": "LoopCtrl.csv", "timing": "LoopCtrl_timing.csv"}
    assert meta["versions"] == master.package_versions() and meta["platform"]
    assert meta["created"].endswith("+00:00") and 0 < meta["seconds"] == round(meta["seconds"], 3)
    # two-space indented, ASCII (non-ASCII escaped), one final newline
    assert r.meta.read_text(encoding="utf-8") == json.dumps(meta, indent=2) + "\n"
    assert not list((tmp_path / "out").glob("*.tmp"))
    # the first rows use the scenario's targets and h of 1500 rpm
    header, rows = _csv(r.csv)
    assert [row[2] for row in rows] == ["1.0", "1.0", "2.0"] and float(rows[2][0]) == pytest.approx(0.24)


@pytest.mark.parametrize("role, mode, cycle, text", [
    ("plant", 1, 3, "fmi2DoStep returned DISCARD; FMU log: [ERROR] plant refuses this cycle"),
    ("plant", 2, 2, "fmi2GetReal returned a non-finite output CA50 = nan"),
    ("plant", 3, 4, "fmi2GetReal returned a non-finite output IMEP = inf"),
    ("controller", 1, 2, "fmi2DoStep returned DISCARD; FMU log: [ERROR] controller refuses this cycle"),
    ("controller", 2, 3, "fmi2GetReal returned a non-finite output SOI = nan"),
    ("controller", 3, 1, "fmi2GetReal returned a non-finite output FQ = inf"),
    ("plant", 6, 3, "fmi2SetReal returned ERROR"),
    ("controller", 6, 1, "fmi2SetReal returned ERROR"),
    ("controller", 6, 4, "fmi2SetReal returned ERROR"),
])
@pytest.mark.parametrize("order", ["gauss-seidel", "jacobi"])
def test_a_failing_fmu_stops_the_run_and_keeps_the_rows(fmus, tmp_path, role, mode, cycle, text, order):
    """The message names the FMU, the cycle and the cause; the rows before it stay; the metadata says so."""
    overrides = {"plant": {}, "controller": {}}
    overrides[role] = {"fail_at": str(cycle), "fail_mode": str(mode)}
    with pytest.raises(master.CosimError) as info:
        master.run(fmus["plant"], fmus["ctrl"], SCENARIO, tmp_path, order=order, overrides=overrides)
    err = info.value
    # a controller output read at the end of cycle k is the command of cycle k + 1
    failed = cycle + 1 if role == "controller" and mode in (2, 3) else cycle
    name = {"plant": "LoopPlant", "controller": "LoopCtrl"}[role]
    message = str(err)
    assert message == (f"{role} FMU {name}.fmu ({name}) at cycle {failed}: {text}; results up to cycle "
                       f"{failed - 1} kept in {tmp_path / 'LoopCtrl.csv'}")
    assert err.status == (2 if mode == 1 else 3)
    assert err.result.csv == tmp_path / "LoopCtrl.csv" and err.result.meta == tmp_path / "LoopCtrl.json"
    assert err.result.cycles_done == failed - 1 and not err.result.ok
    assert err.result.error == message.split("; results up to")[0]
    _check_rows(err.result.csv, _reference(order, failed - 1)[0])
    meta = json.loads(err.result.meta.read_text())
    assert (meta["cycles_done"], meta["completed"], meta["error"]) == (failed - 1, False, err.result.error)


def test_master_run_checks_the_contract_itself(fmus, tmp_path):
    """A controller with an Integer CA50_ref (not the contract's Real) is refused by master.run before any
    FMU is instantiated, naming the mismatch (unusable input, no results written)."""
    from cosim.loop.contract import InterfaceError

    sc = Scenario("int", 3, {"CA50": [(1, 1.0), (3, 1.5)], "IMEP": [(1, 600.0)]})
    with pytest.raises(InterfaceError) as info:
        master.run(fmus["min_plant"], fmus["int_ctrl"], sc, tmp_path)
    assert info.value.problems == ["CA50_ref: type Integer, expected Real"]
    assert not (tmp_path / "IntCtrl.csv").exists()


def test_an_error_logged_before_initialization_is_not_an_initialization_failure(fmus, tmp_path, monkeypatch):
    monkeypatch.setenv("LOOP_FMU_LOG_AT_INSTANTIATION", "1")
    r = master.run(fmus["plant"], fmus["ctrl"], SCENARIO, tmp_path, cycles=2)
    assert r.ok


@pytest.mark.parametrize("role", ["plant", "controller"])
def test_failures_at_initialization(fmus, tmp_path, role):
    name = {"plant": "LoopPlant", "controller": "LoopCtrl"}[role]
    overrides = {"plant": {}, "controller": {}, role: {"fail_mode": "4"}}
    with pytest.raises(FMUError) as info:
        master.run(fmus["plant"], fmus["ctrl"], SCENARIO, tmp_path, overrides=overrides)
    assert not isinstance(info.value, master.CosimError)  # unusable input (exit 2), not a failing FMU
    assert str(info.value) == f"{role} FMU {name}.fmu: initialization failed: fail_mode 4 refused"
    overrides[role] = {"fail_mode": "7"}
    with pytest.raises(FMUError) as info:
        master.run(fmus["plant"], fmus["ctrl"], SCENARIO, tmp_path, overrides=overrides)
    assert str(info.value) == f"{role} FMU {name}.fmu: initialization failed: fail_mode 7 fatal"
    overrides[role] = {"fail_mode": "5"}
    with pytest.raises(master.CosimError) as info:
        master.run(fmus["plant"], fmus["ctrl"], SCENARIO, tmp_path, overrides=overrides)
    port = {"plant": "CA50", "controller": "SOI"}[role]
    assert str(info.value) == (f"{role} FMU {name}.fmu ({name}) at initialization: fmi2GetReal returned a "
                               f"non-finite output {port} = nan")
    assert info.value.result is None and info.value.status == 3
    assert not (tmp_path / "LoopCtrl.csv").exists()
    assert heartbeat.current.cycle == 0  # a supervisor reads: at initialization
    overrides[role] = {"fail_mode": "9"}  # a failing FMI call keeps its status (discard: 2)
    with pytest.raises(master.CosimError) as info:
        master.run(fmus["plant"], fmus["ctrl"], SCENARIO, tmp_path, overrides=overrides)
    assert str(info.value) == f"{role} FMU {name}.fmu ({name}) at initialization: fmi2ExitInitializationMode " \
                              "returned DISCARD"
    assert info.value.status == 2 and info.value.result is None
    # only the coupled outputs must be finite: an initial NaN estimate or T_soc is written as it is
    overrides[role] = {"fail_mode": "8"}
    r = master.run(fmus["plant"], fmus["ctrl"], SCENARIO, tmp_path, overrides=overrides, cycles=1)
    header, rows = _csv(r.csv)
    column = {"plant": "T_soc", "controller": "CA50_adm"}[role]
    assert r.ok and (rows[0][header.index(column)] == "nan") == (role == "controller")
    assert math.isnan(json.loads(r.meta.read_text())["initial"]["plant_outputs"]["T_soc"]) == (role == "plant")


@pytest.mark.parametrize("broken", ["plant", "ctrl"])
def test_an_fmu_that_cannot_be_instantiated(fmus, tmp_path, monkeypatch, broken):
    """Unusable input (FMUError, no status); whatever was instantiated is freed."""
    import zipfile

    closed = []
    real_close = master.FMUInstance.close

    def close(self):
        closed.append(self.path.name)
        real_close(self)

    monkeypatch.setattr(master.FMUInstance, "close", close)
    paths = dict(fmus)
    paths[broken] = tmp_path / "Broken.fmu"
    with zipfile.ZipFile(fmus[broken]) as zin, zipfile.ZipFile(paths[broken], "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml":
                data = re.sub(rb'guid="[^"]*"', b'guid="{00000000-0000-0000-0000-000000000000}"', data)
            zout.writestr(item, data)
    with pytest.raises(FMUError, match="fmi2Instantiate failed") as info:
        master.run(paths["plant"], paths["ctrl"], SCENARIO, tmp_path / "out")
    assert not isinstance(info.value, master.CosimError)
    assert closed == (["Broken.fmu"] if broken == "plant" else ["Broken.fmu", "LoopPlant.fmu"])
    closed.clear()
    master.run(fmus["plant"], fmus["ctrl"], SCENARIO, tmp_path / "ok", cycles=1)
    assert closed == ["LoopPlant.fmu", "LoopCtrl.fmu"]


def test_stop_request_ends_the_run_between_cycles(fmus, tmp_path, monkeypatch):
    beat = heartbeat.current
    seen = []
    real = ResultWriter.write_row

    def write_row(self, values):  # time, cycle, ...
        real(self, values)
        if self.path.name == "LoopCtrl.csv":
            seen.append((beat.cycle, beat.done))
            if values[1] == 2:
                beat.stop = 1

    monkeypatch.setattr(ResultWriter, "write_row", write_row)
    beat.cycle, beat.done = -1, 0  # as cosim.runtime.isolation's worker starts a job
    try:
        with pytest.raises(KeyboardInterrupt):
            master.run(fmus["plant"], fmus["ctrl"], SCENARIO, tmp_path)
    finally:
        beat.stop = 0
    assert seen == [(1, 0), (2, 1)]  # cycle in progress, last one done, as each row is written
    assert (beat.cycle, beat.done) == (3, 2)
    assert len(_csv(tmp_path / "LoopCtrl.csv")[1]) == 2
    meta = json.loads((tmp_path / "LoopCtrl.json").read_text())
    assert meta["cycles_done"] == 2 and meta["completed"] is False


@pytest.fixture
def now(monkeypatch):
    """The progress bar's clock: its ``perf_counter`` returns ``now[0]``."""
    reading = [0.0]
    monkeypatch.setattr(progress_line, "time", type("T", (), {"perf_counter": staticmethod(lambda: reading[0])}))
    return reading


def test_progress_bar(now, monkeypatch):
    out = io.StringIO()
    bar = progress_line.Progress(4, "fig2/PSSC", stream=out, after=0.0, enabled=True)
    now[0] = 0.01
    bar.update(1)
    bar.update(2)  # within 0.1 s of the last: not redrawn
    now[0] = 0.2
    bar.update(2)
    monkeypatch.undo()
    bar.close()
    text = out.getvalue()
    assert text.startswith("\rfig2/PSSC [" + "#" * 7 + " " * 23 + "] 1/4 cycles, ") and text.endswith("/s\n")
    assert text.count("\r") == 2 and "] 2/4 cycles, " in text and "#" * 15 + " " * 15 + "]" in text
    quiet = io.StringIO()
    late = progress_line.Progress(0, "x", stream=quiet, after=60.0, enabled=True)
    assert late.total == 1
    late.update(1)
    late.close()
    off = progress_line.Progress(3, "x", stream=quiet, after=0.0, enabled=False)
    off.update(3)
    off.close()
    assert quiet.getvalue() == "" and not off.shown and not late.shown
    assert progress_line.Progress(3, stream=quiet).enabled is False  # not a terminal

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    assert progress_line.Progress(3, stream=Terminal()).enabled is True and progress_line.Progress(3, stream=object()).enabled \
        is False
    assert progress_line.Progress(3).stream is progress_line.sys.stdout and progress_line.Progress(3).label == ""


def test_package_versions(monkeypatch):
    from importlib import metadata

    versions = master.package_versions()
    assert list(versions) == ["python"] + list(master.VERSION_PACKAGES)
    assert versions["python"] == master.platform.python_version()
    assert versions["fmpy"] == metadata.version("fmpy") and versions["numpy"] == metadata.version("numpy")
    monkeypatch.setattr(master, "VERSION_PACKAGES", ("no-such-package-xyz",))
    assert master.package_versions()["no-such-package-xyz"] is None


def test_a_run_result_is_ok_only_if_complete_and_without_error(tmp_path):
    path = tmp_path / "m.json"
    ok = master.RunResult(path, path, None, cycles=3, cycles_done=3)
    assert ok.ok and not master.RunResult(path, path, None, cycles=3, cycles_done=2).ok
    assert not master.RunResult(path, path, None, cycles=3, cycles_done=3, error="x").ok
    err = master.CosimError("boom", ok, 2)
    assert str(err) == "boom" and err.result is ok and err.status == 2 and master.CosimError("b", None).status == 3


def test_run_passes_preview_and_times_the_run(fmus, tmp_path):
    with pytest.raises(FMUError, match=r"^controller FMU LoopCtrl.fmu: --preview 2: it has no parameter 'preview'$"):
        master.run(fmus["plant"], fmus["ctrl"], SCENARIO, tmp_path, preview=2)
    import time

    start = time.perf_counter()
    r = master.run(fmus["plant"], fmus["ctrl"], SCENARIO, tmp_path, cycles=2)
    wall = time.perf_counter() - start
    assert 0 < r.loop_seconds < r.seconds <= wall
    assert json.loads(r.meta.read_text())["seconds"] == round(r.seconds, 3)


def test_start_time_shifts_every_step(fmus, tmp_path):
    """Step k covers [t0 + (k-1) h, t0 + k h]: the FMUs see t and h (T_soc and P_soc carry them)."""
    r = master.run(fmus["plant"], fmus["ctrl"], SCENARIO, tmp_path, t0=1.5, cycles=3)
    _check_rows(r.csv, _reference("gauss-seidel", 3, t0=1.5)[0], t0=1.5)
    assert json.loads(r.meta.read_text())["t0"] == 1.5


def test_some_optional_outputs(fmus, tmp_path):
    """A controller with the admissible references and solve_time, but no estimates and no status; a plant with
    T_soc but no P_soc, SOC, misfire."""
    r = master.run(fmus["mid_plant"], fmus["mid_ctrl"], SCENARIO, tmp_path, cycles=3)
    header, rows = _csv(r.csv)
    assert header == ["time", "cycle", "CA50_ref", "IMEP_ref", "CA50_adm", "IMEP_adm", "CA50", "IMEP", "SOI",
                      "FQ", "T_soc"]
    assert [float(row[4]) for row in rows] == [0.0, 2.5, 3.5] and [float(row[5]) for row in rows] == [0.0, 619.0,
                                                                                                        649.0]
    assert [float(row[10]) - float(row[8]) for row in rows] == [400.0] * 3  # T_soc = 400 + SOI
    header, rows = _csv(r.timing)
    assert [float(row[2]) for row in rows] == pytest.approx([2.0, 2.12, 2.24], rel=1e-12)


def _fake_clock(monkeypatch, step: float = 1.0):
    """time.perf_counter (and process_time) as master and its progress line see it: ``step`` s later on every
    call."""
    ticks = iter(range(10 ** 6))
    tick = staticmethod(lambda: step * next(ticks))
    clock = type("T", (), {"perf_counter": tick, "process_time": tick})
    monkeypatch.setattr(master, "time", clock)
    monkeypatch.setattr(progress_line, "time", clock)


@pytest.mark.parametrize("progress", [True, False, None])
def test_progress_of_a_run(fmus, tmp_path, monkeypatch, capsys, progress):
    _fake_clock(monkeypatch)
    r = master.run(fmus["plant"], fmus["ctrl"], SCENARIO, tmp_path, cycles=2, progress=progress)
    out = capsys.readouterr().out
    if progress:
        assert out.startswith("\rloop/LoopCtrl [" + "#" * 15 + " " * 15 + "] 1/2 cycles, ") and out.endswith("\n")
        assert "] 2/2 cycles, " in out
    else:
        assert out == ""  # not a terminal (None) or off
    assert r.seconds > r.loop_seconds > 0


def test_progress_bar_timing(now):
    """Shown from ``after`` s on (inclusive), redrawn at most every 0.1 s, with the rate since the start."""
    out = io.StringIO()
    bar = progress_line.Progress(2000, "x", stream=out, after=2.0, enabled=True)
    now[0] = 1.0
    bar.update(500)
    assert out.getvalue() == ""
    now[0] = 2.0
    bar.update(1000)
    assert out.getvalue() == "\rx [" + "#" * 15 + " " * 15 + "] 1000/2000 cycles, 500/s"
    now[0] = 2.0625
    bar.update(1500)
    assert "1500" not in out.getvalue()
    now[0] = 2.0 + 0.1
    bar.update(2000)
    assert out.getvalue().endswith("\rx [" + "#" * 30 + "] 2000/2000 cycles, 952/s")
    now[0] = 2.5
    bar.update(2000)
    assert out.getvalue().count("\r") == 3
    # by default shown from 2 s on
    now[0] = 0.0
    late = io.StringIO()
    bar = progress_line.Progress(4, stream=late, enabled=True)
    for now[0], done, shown in ((1.5, 1, ""), (2.0, 2, "\r [" + "#" * 15 + " " * 15 + "] 2/4 cycles, 1/s")):
        bar.update(done)
        assert late.getvalue() == shown
    # no time passed yet: rate 0 (no division by zero)
    zero = io.StringIO()
    now[0] = 5.0
    progress_line.Progress(3, "z", stream=zero, after=0.0, enabled=True).update(1)
    assert zero.getvalue() == "\rz [" + "#" * 10 + " " * 20 + "] 1/3 cycles, 0/s"
    half = io.StringIO()
    bar = progress_line.Progress(3, "z", stream=half, after=0.0, enabled=True)
    now[0] = 5.5
    bar.update(3)
    assert half.getvalue().endswith("3/3 cycles, 6/s")


def test_metadata_is_complete_before_the_first_step(fmus, tmp_path, monkeypatch):
    """Written before the first step (so a run that dies keeps it), then completed; a scenario without a file."""
    seen = []
    real = ResultWriter.write_row

    def write_row(self, values):
        if self.path.name == "LoopCtrl.csv" and not seen:
            seen.append(json.loads((tmp_path / "LoopCtrl.json").read_text()))
        real(self, values)

    monkeypatch.setattr(ResultWriter, "write_row", write_row)
    r = master.run(fmus["plant"], fmus["ctrl"], SCENARIO, tmp_path, cycles=2)
    first, final = seen[0], json.loads(r.meta.read_text())
    assert (first["cycles_done"], first["completed"], first["error"], first["signal"]) == (0, False, None, None)
    assert "seconds" not in first and list(final) == list(first) + ["seconds"]
    assert {k: v for k, v in final.items() if k not in ("cycles_done", "completed", "seconds")} == \
        {k: v for k, v in first.items() if k not in ("cycles_done", "completed")}
    assert (final["cycles_done"], final["completed"]) == (2, True)
    assert first["scenario"]["path"] is None and first["scenario"]["sha256"] is None


def test_metadata_records_the_parameters_a_controller_fixed_at_build(fmus, tmp_path):
    """Local constants standing for contract parameter ports: their modelDescription start values, by FMU name
    (through the map); a local constant that is no parameter port is not a parameter."""
    fixed = [Var("N", "local", "Integer", start=7, variability="constant"),
             Var("SOI_max_deg", "local", start=40.5, unit="CAD", variability="constant"),
             Var("offset_free", "local", "Boolean", start=1, variability="constant"),
             Var("gain", "local", start=3.0, variability="constant")]
    ctrl = build_fmu(tmp_path, "FixedCtrl", CTRL_VARS[:4] + CTRL_VARS[4 + 2 * P:6 + 2 * P] + fixed, step=MIN_CTRL_STEP)
    r = master.run(fmus["min_plant"], ctrl, SCENARIO, tmp_path / "out",
                   cmap={"controller": {"SOI_max": Link("SOI_max_deg")}})
    parameters = json.loads(r.meta.read_text())["parameters"]
    assert parameters["controller_fixed"] == {"N": 7, "SOI_max_deg": 40.5, "offset_free": True}
    assert parameters["plant_fixed"] == {} and not set(parameters["controller"]) & set(parameters["controller_fixed"])
