"""Result CSVs: rows written as ``repr`` writes their values (cosim.loop.results.ResultWriter), read back by
cosim.loop.results.read_results (metrics, plots, paper)."""
from __future__ import annotations

import random
import struct
import tracemalloc

import numpy as np
from fmpy.util import read_csv

from cosim.loop import master
from cosim.loop.results import ResultWriter, read_results
from cosim.loop.scenario import load_scenario


def test_read_results_equals_fmpy_bit_for_bit_with_less_memory(plant_fmu, built, tmp_path):
    """A real run's CSV and timing CSV read as fmpy.util.read_csv reads them, bit for bit."""
    r = master.run(plant_fmu, built("PSSC"), load_scenario("fig2"), tmp_path, cycles=300, progress=False)
    for path in (r.csv, r.timing):
        ref = read_csv(str(path))
        tracemalloc.start()
        ours = read_results(path)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert ours.dtype == ref.dtype and ours.shape == ref.shape == (300,)
        for name in ref.dtype.names:
            assert np.array_equal(ours[name].view(np.int64), ref[name].view(np.int64)), name
    header, *body = r.csv.read_text().splitlines(keepends=True)
    big = tmp_path / "big.csv"
    big.write_text(header + "".join(body * 20))  # 6,000 rows: fixed costs no longer dominate
    tracemalloc.start()
    read_csv(str(big))
    fmpy_peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    tracemalloc.start()
    read_results(big)
    our_peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert our_peak < fmpy_peak / 3  # measured 10,000 rows: 1.0 KB/row (fmpy) vs 0.18 KB/row


def test_read_results_header_only(tmp_path):
    """A run that failed in its first cycle leaves a header: zero rows, the columns named."""
    path = tmp_path / "x.csv"
    path.write_text('"time","cycle","CA50"\n')
    data = read_results(path)
    assert data.shape == (0,) and data.dtype.names == ("time", "cycle", "CA50")


def test_a_row_is_the_repr_of_each_value_and_integer_columns_are_integers(tmp_path):
    """Floats as ``repr`` writes them (shortest round trip, its exponent form), including the awkward ones and
    random bit patterns; integer columns from an int, a float (truncated, as ``int``) or a Boolean (0/1)."""
    awkward = [0.1 + 0.2, 1e16, 9999999999999998.0, 1e-4, 9.999999999999999e-05, 1e-5, -0.0, 5e-324,
               1.7976931348623157e308, 2.0 ** 53 + 2, 123456.0, float("nan"), float("inf"), -float("inf"), 7, -3]
    rng = random.Random(5)
    floats = awkward + [struct.unpack("<d", rng.getrandbits(64).to_bytes(8, "little"))[0] for _ in range(2000)]
    rows = [(0.12 * k, k, floats[k % len(floats)], floats[-k], True if k % 2 else False, 3.7 - k)
            for k in range(len(floats))]
    with ResultWriter(tmp_path / "r.csv", ["cycle", "x", "y", "flag", "status"], integers=("cycle", "flag", "status")) as w:
        for row in rows:
            w.write_row(row)
    lines = (tmp_path / "r.csv").read_text().splitlines()
    assert lines[0] == '"time","cycle","x","y","flag","status"'
    assert lines[1:] == [f"{t!r},{k},{x!r},{y!r},{1 if flag else 0},{int(status)}" for t, k, x, y, flag, status in rows]
