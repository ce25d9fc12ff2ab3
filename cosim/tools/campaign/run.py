"""``run_campaign``: load, expand, run what is not done, write the tables and figures."""
from __future__ import annotations

import math
import sys
import time
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

from cosim.loop.progress import Progress
from cosim.runtime.exits import EXIT_FAIL, EXIT_INTERRUPTED, EXIT_OK
from cosim.tools.campaign.executors import _run_dask, _run_local
from cosim.tools.campaign.expand import Job, check, expand
from cosim.tools.campaign.file import Campaign, load_campaign
from cosim.tools.campaign.figures import plot_boxes, plot_traces
from cosim.tools.campaign.response import responses, without_noisy_overshoot
from cosim.tools.campaign.store import DONE, RESULT, is_done, job_dir, job_metrics, write_job_file, write_result, write_table
from cosim.tools.campaign.summary import write_summary


def write_reports(out: Path, camp: Campaign, jobs: Sequence[Job], figures: bool = True) -> Tuple[Path, Path, int]:
    """campaign.csv, the figures and summary.md for what is in DIR; returns (csv, md, failed count)."""
    table, rows = write_table(out, jobs)
    resp = responses(out, jobs)
    shown = without_noisy_overshoot(rows, resp)
    pngs: List[Path] = []
    if figures:
        box = plot_boxes(out, shown, resp)
        pngs = ([box] if box else []) + plot_traces(out, resp)
    md = write_summary(out, camp, shown, pngs, resp)
    return table, md, sum(r["status"] != DONE for r in rows)


# -- progress -------------------------------------------------------------------------------------
class Tally:
    """A campaign's jobs done, failed and remaining, with an ETA, on the progress line
    (:class:`cosim.loop.progress.Progress`: redrawn on a terminal, one line per 10 % in a file)."""

    def __init__(self, total: int, skipped: int, stream=None):
        self.total, self.skipped = total, skipped
        self.done = self.failed = 0
        self.progress = Progress(total, stream=stream if stream is not None else sys.stderr, after=0.0, every=0.0,
                                 log=True)

    @property
    def remaining(self) -> int:
        return self.total - self.skipped - self.done - self.failed

    def line(self) -> str:
        ran = self.done + self.failed
        elapsed = self.progress.elapsed()
        eta = elapsed / ran * self.remaining if ran else float("nan")
        eta_s = f"{eta:.0f} s" if math.isfinite(eta) else "-"
        skipped = f" ({self.skipped} already done)" if self.skipped else ""
        return (f"{self.progress.bar(self.total - self.remaining)} done {self.done + self.skipped}{skipped}, "
                f"failed {self.failed}, remaining {self.remaining}, {elapsed:.0f} s, ETA {eta_s}")

    def update(self, ok: bool) -> None:
        if ok:
            self.done += 1
        else:
            self.failed += 1
        self.progress.update(self.total - self.remaining, self.line())

    def close(self) -> None:
        self.progress.close()


def _reports_current(out: Path, jobs: Sequence[Job]) -> bool:
    """campaign.csv and summary.md exist and are newer than every job's result record."""
    try:
        written = min((out / "campaign.csv").stat().st_mtime, (out / "summary.md").stat().st_mtime)
        return all((job_dir(out, j) / RESULT).stat().st_mtime <= written for j in jobs)
    except OSError:
        return False


def run_campaign(path, out: Optional[Path] = None, *, workers: Optional[int] = None, dask: Optional[str] = None,
                 map_path=None, fmus_dir: Optional[Path] = None, figures: bool = True,
                 step_timeout: Optional[float] = None, stream=None, seeds: Optional[int] = None) -> int:
    """Load, expand, run what is not done, write the tables; the exit status (0 all completed, 1 not,
    130 interrupted).
    ``map_path`` replaces the campaign file's ``map``; ``seeds`` keeps the file's first that many seeds
    (the same jobs, ids and folders as theirs in the whole campaign)."""
    from cosim.tools.campaign.file import CampaignError

    camp = load_campaign(path)
    if map_path is not None:
        camp.map = str(Path(map_path).resolve())
    if seeds is not None:
        if isinstance(seeds, bool) or not isinstance(seeds, int) or not 1 <= seeds <= len(camp.seeds):
            raise CampaignError(f"--seeds {seeds}: {path} has {len(camp.seeds)} seed(s); keep 1 .. "
                                f"{len(camp.seeds)} of them")
        camp.seeds = camp.seeds[:seeds]
    jobs = expand(camp, fmus_dir)
    check(jobs, path)
    out = Path(out) if out else Path("results") / "campaigns" / camp.name
    out.mkdir(parents=True, exist_ok=True)
    stream = stream if stream is not None else sys.stderr
    todo = [j for j in jobs if not is_done(out, j)]
    for j in todo:
        write_job_file(out, j)
    from cosim.runtime.jobs import default_workers

    n = workers or default_workers()
    where = f"Dask {dask}" + (f" ({n} worker processes)" if dask == "local" else "") if dask else \
        f"{n} local worker(s)"
    print(f"campaign {camp.name}: {len(jobs)} jobs, {len(jobs) - len(todo)} already done, "
          f"{len(todo)} to run on {where}; results in {out}", file=stream)
    bar = Tally(len(jobs), len(jobs) - len(todo), stream)

    def on_result(job: Job, record: Dict[str, object]) -> None:
        if record.get("status") == DONE:  # kept in the record: a rerun's tables need not read the CSVs again
            record = {**record, "metrics": job_metrics(out, job)}
        write_result(out, job, record)
        if record.get("status") != "interrupted":  # a job stopped by Ctrl-C did not fail: it runs again
            bar.update(record.get("status") == DONE)

    interrupted = False
    started = time.perf_counter()
    try:
        if todo:
            if dask:
                _run_dask(todo, out, dask, workers, on_result, step_timeout)
            else:
                _run_local(todo, out, workers, on_result, step_timeout)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        bar.close()
    ran = bar.done + bar.failed
    if ran or not _reports_current(out, jobs):
        table, md, failed = write_reports(out, camp, jobs, figures)
    else:  # nothing ran and the reports are newer than every result: they stand
        table, md = out / "campaign.csv", out / "summary.md"
        failed = sum(not is_done(out, j) for j in jobs)
    print(f"{ran} job(s) run in {time.perf_counter() - started:.1f} s: {bar.done} completed, {bar.failed} failed; "
          f"{len(jobs) - failed} of {len(jobs)} complete", file=stream)
    if interrupted:
        print(f"interrupted: the {ran} finished job(s) are kept; rerun the same command to run the rest",
              file=stream)
    print(f"table:   {table}\nsummary: {md}", file=stream)
    return EXIT_INTERRUPTED if interrupted else EXIT_OK if failed == 0 else EXIT_FAIL
