"""The native controller law (fmu_controller/native/) against the Python CycleController, cycle for cycle.

A closed loop of the Python engine model (fmu_plant/engine.py, with cyclic variability and measurement
noise) and the Python controller is recorded; its measurements, targets and previews are replayed into
the C law built from the same controller's generated design.  SOI, FQ, the admissible reference and the
estimates must agree to 1e-6 and the status bits exactly, every cycle.

Why 1e-6: both solve the same QP with the same DAQP 0.11.0 code, settings and warm start, so they take
the same active sets and differ by round-off (the law's products are summed in another order than
numpy's BLAS); the bound is DAQP's primal feasibility tolerance ``primal_tol = 1e-6``, the largest
difference two correct solutions of the QP may show.  The measured difference is printed with ``-s``.

The law is compiled once per source version into pytest's cache (``.pytest_cache/d/native_law``, or a
session folder when the cache is off); without a C compiler the tests skip.
"""
from __future__ import annotations

import re
from collections import deque

import numpy as np
import pytest

from cosim.fmi.c_build import c_compiler
from cosim.tools.native_build import law_library
from fmu_controller.controller import MAX_PREVIEW, ControllerSettings, CycleController, Status
from fmu_controller.linear_model import LinearModel
from fmu_controller.native_design import check_native, design_source, write_design
from tests.arx_plant import identify, simulate
from fmu_controller.psscplus_fmu import PSSC_PLUS
from fmu_plant.engine import RCCIEngineModel, Variability
from tests.native_law import FIELDS, NativeLaw, build

MODEL = "models/rcci_linear.json"
CYCLES = 120
TOL = 1e-6
#: CA50 [CAD aTDC] and IMEP [kPa] targets from a cycle on: steps, an inadmissible load (IMEP 900 needs
#: FQ > FQ_max) and one CA50 beyond CA50_max
SCHEDULE = [(0, 7.0, 600.0), (15, 9.0, 540.0), (30, 7.0, 680.0), (45, 6.0, 900.0), (60, 30.0, 600.0),
            (75, 8.0, 560.0), (95, 7.0, 640.0)]

CONFIGS = {
    "pssc": {},
    "pssc_preview": {"preview": 4},
    "dsmc": {"law": "dsmc"},
    "dsmc_preview": {"law": "dsmc", "preview": 1},
    "psscplus": dict(PSSC_PLUS),
    "pssc_jacobi": {"delay_cycles": 2},
    "dsmc_jacobi_offset_free": {"law": "dsmc", "delay_cycles": 3, "offset_free": True},
    "pssc_steady_map_no_preview": {"steady_map": True, "offset_free": True},
    "pssc_solver_failing": {"solver_options": {"iter_limit": 2}},   # DAQP's iteration limit: fallbacks
    "psscplus_solver_failing": {**PSSC_PLUS, "solver_options": {"iter_limit": 2}},   # the map on a shifted plan
}

pytestmark = pytest.mark.skipif(c_compiler() is None,
                                reason="no C compiler (cc, gcc, clang or $CC): the native law is compiled here")


def target(k):
    """(CA50, IMEP) target of cycle k."""
    return next((c, i) for start, c, i in reversed(SCHEDULE) if k >= start)


def record(controller, cycles=CYCLES, faults=None, delay=1, save_after=None):
    """Closed loop of the engine model and ``controller``: [(step arguments, ControllerOutput)].  The plant
    applies each command ``delay`` cycles after the measurement it answers (2: a Jacobi master).  After the
    step of cycle ``save_after`` the controller's state is saved (which cold-starts its DAQP)."""
    engine = RCCIEngineModel(variability=Variability(cv_CA50=0.3, cv_IMEP=3.0, noise_CA50=0.2, noise_IMEP=2.0,
                                                     seed=7))
    o = controller.initial_output()
    queue = deque([(o.SOI, o.FQ)] * delay)
    rows = []
    faults = faults or {}
    for k in range(cycles):
        r = engine.step(*queue.popleft())
        ref = target(k + 1)
        preview = [target(k + 1 + j) for j in range(1, MAX_PREVIEW + 1)]
        args = [r.CA50, r.IMEP, *ref, [p[0] for p in preview], [p[1] for p in preview]]
        for i, value in faults.get(k, {}).items():
            if i < 4:
                args[i] = value
            else:
                args[i // 10][i % 10] = value
        o = controller.step(*args)
        queue.append((o.SOI, o.FQ))
        rows.append((args, o))
        if k == save_after:
            controller.get_state()
    return rows


@pytest.fixture(scope="module")
def model():
    return LinearModel.from_json(MODEL)


@pytest.fixture
def native(tmp_path):
    """native(controller) -> the C law of its design (a fresh instance at the operating point), built before
    the controller steps (the design is what the constructor computed)."""
    made = []

    def make(controller, name="law"):
        law = build(controller, tmp_path / name)
        made.append(law)
        return law

    yield make
    for law in made:
        law.close()


def replay(law, rows):
    """The largest |C - Python| of each output over the recorded cycles; asserts the status every cycle."""
    worst = dict.fromkeys(FIELDS, 0.0)
    for k, (args, o) in enumerate(rows):
        c = law.step(*args)
        assert c.status == int(o.status), f"cycle {k}: status {Status(c.status)!r} (C) vs {o.status!r} (Python)"
        for name in FIELDS:
            a, b = getattr(c, name), getattr(o, name)
            if np.isnan(b):
                assert np.isnan(a), f"cycle {k}: {name} {a} (C) vs NaN (Python)"
                continue
            worst[name] = max(worst[name], abs(a - b))
    return worst


def assert_parity(law, rows, label):
    worst = replay(law, rows)
    print(f"{label}: largest |C - Python| {worst}")
    for name, value in worst.items():
        assert value <= TOL, f"{label}: {name} differs by {value:.3g} > {TOL}"


@pytest.mark.parametrize("config", sorted(CONFIGS))
def test_native_law_equals_python_controller_on_a_closed_loop(model, native, config):
    settings = ControllerSettings(**CONFIGS[config])
    controller = CycleController(model, settings)
    law = native(controller)
    assert law.initial_output().SOI == controller.initial_output().SOI
    rows = record(controller, delay=settings.delay_cycles)
    assert_parity(law, rows, config)
    if config.endswith("solver_failing"):    # the plan shifted to its last move, then the DSMC
        shifted = [Status.FALLBACK_SHIFTED] * (settings.N - 1)
        statuses = [o.status for _, o in rows]
        assert any(statuses[k:k + settings.N] == shifted + [Status.FALLBACK_DSMC] for k in range(len(rows)))
    if settings.law == "pssc":               # ... and the admissible-target projection (IMEP 900, CA50 30)
        assert any(abs(o.IMEP_adm - 900.0) > 1.0 for args, o in rows if args[3] == 900.0)


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")   # Python's estimate overflows too
def test_native_law_equals_python_controller_on_rejected_inputs_and_a_diverged_estimate(model, native):
    """NaN and implausible measurements, targets and previews, and a measurement so large that the
    estimate overflows (status ESTIMATE_RESET): the same bits and outputs."""
    settings = ControllerSettings(preview=4, meas_CA50_range=(-1e308, 1e308))
    faults = {20: {0: float("nan")}, 21: {2: float("nan")}, 22: {3: 1e6}, 30: {40: float("nan")},
              31: {51: -1e4}, 40: {0: 1e300}, 41: {0: 1e300, 2: float("inf")}}
    controller = CycleController(model, settings)
    law = native(controller)
    rows = record(controller, faults=faults)
    statuses = [int(o.status) for _, o in rows]
    for bit in (Status.MEAS_REJECTED, Status.REF_REJECTED, Status.ESTIMATE_RESET):
        assert any(s & bit for s in statuses), f"the sequence never sets {bit!r}"
    assert_parity(law, rows, "faults")


def test_native_instances_are_independent(model, native):
    """Three instances of one design in one process, two stepped alternately with different measurements,
    give what each gives alone (no state outside the instance)."""
    controller = CycleController(model, ControllerSettings(preview=4))
    alone = native(controller)
    first, second = NativeLaw(alone.library), NativeLaw(alone.library)
    rows_a = record(controller, cycles=40)
    rows_b = [[a[0] + 0.5, a[1] - 5.0, *a[2:]] for a, _ in rows_a]
    expected = [alone.step(*b) for b in rows_b]
    for (args_a, o), args_b, e in zip(rows_a, rows_b, expected):
        ca, cb = first.step(*args_a), second.step(*args_b)
        assert abs(ca.SOI - o.SOI) <= TOL and ca.status == int(o.status)
        assert (cb.SOI, cb.FQ, cb.status) == (e.SOI, e.FQ, e.status)
    assert second.cycle == 40
    second.reset()
    assert second.cycle == 0 and second.step(*rows_b[0]).SOI == expected[0].SOI
    first.close()
    second.close()


def test_generated_design_is_deterministic(model):
    """The same settings give the same C text, byte for byte, from two separately built controllers."""
    s = ControllerSettings(**PSSC_PLUS, N=2)
    a = design_source(CycleController(model, s))
    b = design_source(CycleController(model, s))
    assert a == b
    assert "static const double rcci_law_design_H[" in a[1] and "rcci_law_design_map_cells" in a[1]


@pytest.mark.parametrize("settings, words", [
    ({"objective": "socp", "solver": "clarabel"}, "objective='socp'"),
    ({"solver": "proxqp"}, "solver='proxqp'"),
    ({"kf_mode": "time_varying"}, "kf_mode='time_varying'"),
    ({"solver_options": {"max_iter": 5}}, "['max_iter'] are not DAQP settings"),
    ({"solver_options": {"iter_limit": float("nan")}}, "solver_options['iter_limit'] must be a finite number"),
])
def test_design_export_refuses_what_the_native_law_does_not_implement(model, settings, words):
    with pytest.raises(ValueError) as info:
        check_native(ControllerSettings(**settings), model)
    assert words in str(info.value)


def test_the_native_status_bits_and_limits_are_the_controllers():
    """rcci_law.h's RCCI_LAW_* status bits are :class:`Status`'s, name for name, and its delay and
    preview limits are controller.py's."""
    from pathlib import Path

    import fmu_controller
    from fmu_controller.controller import MAX_DELAY_CYCLES

    header = (Path(fmu_controller.__file__).parent / "native" / "rcci_law.h").read_text()
    defined = {m[1]: int(m[2]) for m in re.finditer(r"(?m)^#define RCCI_LAW_(\w+) (\d+)$", header)}
    bits = {name: int(flag) for name, flag in Status.__members__.items() if flag}
    assert {name: defined.get(name) for name in bits} == bits
    assert (defined["MAX_DELAY_CYCLES"], defined["MAX_PREVIEW"]) == (MAX_DELAY_CYCLES, MAX_PREVIEW)


def test_native_state_round_trip_continues_as_the_python_controller(model, native):
    """Saving the state cold-starts DAQP in both implementations (the Python controller's get_state): the
    law stays at parity after it, an instance restored from the saved bytes continues bit for bit as the
    live one, and bytes of another design or with a non-finite command are refused."""
    controller = CycleController(model, ControllerSettings(**PSSC_PLUS))
    law = native(controller)
    save = 45                                     # inside the inadmissible IMEP step: constraints active
    rows = record(controller, cycles=80, save_after=save)
    live = []
    for k, (args, o) in enumerate(rows):
        c = law.step(*args)
        assert c.status == int(o.status) and abs(c.SOI - o.SOI) <= TOL and abs(c.FQ - o.FQ) <= TOL, k
        if k == save:
            state = law.get_state()
        elif k > save:
            live.append((c.SOI, c.FQ, c.CA50_adm, c.IMEP_adm, c.status))
    restored = NativeLaw(law.library)
    assert restored.set_state(state) and restored.cycle == save + 1
    assert [(c.SOI, c.FQ, c.CA50_adm, c.IMEP_adm, c.status)
            for c in (restored.step(*args) for args, _ in rows[save + 1:])] == live
    other = native(CycleController(model, ControllerSettings(law="dsmc")), "dsmc")
    assert not other.set_state(state)             # another design's bytes
    header = 6 * 8                                # longs, then x_prior, x_post, u_last, ...
    na = 6                                        # 4 states + the offset-free disturbance
    bad = bytearray(state)
    bad[header + 2 * na * 8:header + (2 * na + 1) * 8] = np.float64(np.nan).tobytes()   # u_last[0]
    assert not restored.set_state(bytes(bad)) and restored.cycle == len(rows)
    restored.close()


def test_native_qp_vectors_carry_nothing_from_cycle_to_cycle(model, tmp_path):
    """A row of the QP vectors that only the preview term moves (the generated design's Mall row 0 zeroed,
    Md's kept) is rebuilt every cycle: an instance restored from the state saved between two target
    changes continues bit for bit as the live one, which has added the preview term of the first change."""
    controller = CycleController(model, ControllerSettings(preview=4))
    _, design_c = write_design(controller, tmp_path)
    text = design_c.read_text()
    body = re.search(r"rcci_law_design_Mall\[\d+\] = \{(.*?)\};", text, re.S)
    values = body[1].split(",")
    cols = model.n + 2
    assert any(float(v) != 0.0 for v in values[:cols])
    values[:cols] = [" 0.0"] * cols
    design_c.write_text(text[:body.start(1)] + ",".join(values) + text[body.end(1):])
    law = NativeLaw(law_library([design_c], tmp_path / "law.so"))
    rows = record(controller, cycles=40)
    save = 20                                     # after the preview of the change at 15, before the one at 30
    live = []
    for k, (args, _) in enumerate(rows):
        c = law.step(*args)
        if k == save:
            state = law.get_state()
        elif k > save:
            live.append((c.SOI, c.FQ, c.status))
    restored = NativeLaw(law.library)
    assert restored.set_state(state)
    assert [(c.SOI, c.FQ, c.status) for c in (restored.step(*args) for args, _ in rows[save + 1:])] == live
    restored.close()
    law.close()


def test_native_law_equals_python_controller_on_a_black_box_arx_model(native):
    """A model of non-physical states (``identify_arx``, with its own process noise and no T_soc/P_soc):
    the same commands and statuses on a closed loop of the ARX plant it was identified on, and NaN
    estimates from both."""
    model = LinearModel.from_dict(identify())
    settings = ControllerSettings(SOI_min=13, SOI_max=37, FQ_min=26, FQ_max=34, IMEP_min=160, IMEP_max=1600,
                                  CA50_min=-8, CA50_max=32, preview=4)
    for law_name in ("pssc", "dsmc"):
        controller = CycleController(model, settings, law=law_name)
        law = native(controller, law_name)
        o = controller.initial_output()
        u = [np.array([o.SOI, o.FQ])]
        rows = []
        for k in range(60):
            y = simulate(np.array(u), noise=0.2, seed=1)[-1]     # the plant's output for the inputs so far
            ref = (10.0 + (k // 20), 850.0 + 40.0 * (k // 20 % 2))
            args = [float(y[0]), float(y[1]), *ref, [ref[0]] * MAX_PREVIEW, [ref[1]] * MAX_PREVIEW]
            o = controller.step(*args)
            rows.append((args, o))
            u.append(np.array([o.SOI, o.FQ]))
        assert_parity(law, rows, f"arx {law_name}")
        assert np.isnan(rows[-1][1].T_soc_est) and np.isnan(law.initial_output().P_soc_est)
