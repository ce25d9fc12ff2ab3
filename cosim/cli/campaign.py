"""``rcci-cosim campaign``: scenarios x controllers x seeds x parameter grids (cosim.tools.campaign)."""
from __future__ import annotations

from pathlib import Path

from cosim.cli.common import add_loop_options, check_step_timeout


def add_parser(sub) -> None:
    ca = sub.add_parser(
        "campaign", help="run scenarios x controllers x seeds x parameter grids; statistics per group",
        description="Expand a campaign file (models/campaigns/*.toml; see cosim/tools/campaign/) into jobs (one "
                    "`run` each), run those not done yet on a local pool of isolated worker processes or on a "
                    "Dask cluster, and write <out>/runs/<job-id>/, campaign.csv, summary.md and PNGs. A failed "
                    "job is recorded and the others go on; rerunning skips completed jobs. Exit 0 if every job "
                    "completed, 1 otherwise, 2 for an unusable campaign file, 130 on Ctrl-C.")
    ca.add_argument("file", help="campaign file (TOML)")
    ca.add_argument("--out", metavar="DIR", help="results folder (default: results/campaigns/<name>)")
    ca.add_argument("--workers", type=int, metavar="N",
                    help="local worker processes (default: the cores, at most 4); with --dask local: Dask workers")
    ca.add_argument("--dask", metavar="ADDRESS", help="run on the Dask scheduler at ADDRESS (tcp://host:8786), or "
                    "'local' for a LocalCluster of --workers processes (needs pip install 'rcci-cosim[dask]')")
    add_loop_options(ca, "map", notes={"map": "instead of the campaign file's `map`"})
    ca.add_argument("--seeds", type=int, metavar="N", help="run only the file's first N seeds (a quick look at a "
                    "large campaign; the jobs are those of the whole campaign, so a later full run reuses them)")
    add_loop_options(ca, "fmus", "step_timeout")
    ca.set_defaults(func=command)


def command(args) -> int:
    from cosim.tools.campaign import run_campaign

    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers {args.workers}: must be >= 1")
    return run_campaign(args.file, Path(args.out) if args.out else None, workers=args.workers, dask=args.dask,
                        map_path=args.map, fmus_dir=Path(args.fmus) if args.fmus else None,
                        step_timeout=check_step_timeout(args.step_timeout), seeds=args.seeds)
