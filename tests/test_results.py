"""Result CSVs: rows written as ``repr`` writes their values (cosim.loop.results.ResultWriter), read back by
cosim.loop.results.read_results (metrics, plots, paper)."""
from __future__ import annotations

import random
import struct
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
from fmpy.util import read_csv

from cosim.loop import master
from cosim.loop import row_format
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


@pytest.fixture(params=["C", "Python"])
def formatter(request, monkeypatch):
    """Rows formatted by the C formatter (skipped where it cannot be built) or by Python."""
    if request.param == "Python":
        monkeypatch.setenv("RCCI_ROW_FORMAT", "python")
    elif row_format.library() is None:
        pytest.skip("no C formatter here (no C compiler)")
    return request.param


def test_the_c_formatter_is_built_into_its_own_folder_of_the_cache(tmp_path, monkeypatch):
    """``<cache>/row_format/``, beside the compiled source FMUs' ``<cache>/compiled/`` (one folder per FMU
    SHA-256, nothing else)."""
    if row_format.library() is None:
        pytest.skip("no C formatter here (no C compiler)")
    monkeypatch.setenv("RCCI_COSIM_CACHE", str(tmp_path))
    monkeypatch.setattr(row_format, "_tried", False)
    monkeypatch.setattr(row_format, "_library", None)
    built = Path(row_format.library()._name)
    assert built.parent == tmp_path / "row_format" and built.is_file() and not (tmp_path / "compiled").exists()


def _random_floats(n: int, seed: int = 5):
    """Awkward floats (repr's notation limits, signed zero, the extremes, not finite) and random bit patterns."""
    awkward = [0.1 + 0.2, 1e16, 9999999999999998.0, 1e-4, 9.999999999999999e-05, 1e-5, -0.0, 0.0, 5e-324,
               2.2250738585072014e-308, 1.7976931348623157e308, 2.0 ** 53 + 2, 1e22, 1e23, 123456.0, 1.5e-7, 1e100,
               float("nan"), float("inf"), -float("inf")]
    rng = random.Random(seed)
    return awkward + [struct.unpack("<d", rng.getrandbits(64).to_bytes(8, "little"))[0] for _ in range(n)] + \
        [round(rng.uniform(-1e3, 1e3), rng.randint(0, 12)) for _ in range(n)]


def test_a_row_is_the_repr_of_each_value_and_integer_columns_are_integers(tmp_path, formatter):
    """Floats as ``repr`` writes them (shortest round trip, its notation), integer columns as ``%d`` writes an
    int, a float (truncated, as ``int``) or a Boolean (0/1): by the C formatter and by Python alike."""
    floats = _random_floats(3000)
    rows = [(0.12 * k, k, floats[k], floats[-k], k % 2 == 1, 3.7 - k) for k in range(len(floats))]
    rows.append((1.0, 2, 3.0, 4.0, True, 1e20))  # an integer beyond what C holds: Python writes the row
    with ResultWriter(tmp_path / "r.csv", ["cycle", "x", "y", "flag", "status"], integers=("cycle", "flag", "status"),
                      floats=True) as w:
        for row in rows:
            w.write_row(row)
    lines = (tmp_path / "r.csv").read_text().splitlines()
    assert lines[0] == '"time","cycle","x","y","flag","status"'
    assert lines[1:] == [f"{t!r},{k},{x!r},{y!r},{1 if flag else 0},{int(status)}" for t, k, x, y, flag, status in rows]


def test_a_writer_whose_first_row_holds_an_int_in_a_float_column_writes_it_as_python_does(tmp_path, formatter):
    with ResultWriter(tmp_path / "r.csv", ["x"], floats=True) as w:
        w.write_row((1.5, 2))
        w.write_row((2.5, 3.0))
    assert (tmp_path / "r.csv").read_text().splitlines()[1:] == ["1.5,2", "2.5,3.0"]


@pytest.mark.slow
def test_the_c_formatter_writes_repr_of_a_million_random_floats(tmp_path):
    if row_format.library() is None:
        pytest.skip("no C formatter here (no C compiler)")
    text = row_format.formatter([False] * 1000)
    for seed in range(1000):
        values = tuple(_random_floats(500, seed)[:1000])
        assert bytes(text(values)) == (",".join(map(repr, values)) + "\n").encode()
