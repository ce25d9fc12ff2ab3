"""Result CSVs read back by cosim.loop.results.read_results (metrics, plots, paper)."""
from __future__ import annotations

import tracemalloc

import numpy as np
from fmpy.util import read_csv

from cosim.loop import master
from cosim.loop.results import read_results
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
