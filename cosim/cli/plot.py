"""``rcci-cosim plot``: overlay result CSVs in the paper's layout."""
from __future__ import annotations

from pathlib import Path

from cosim.runtime.exits import EXIT_OK


def add_parser(sub) -> None:
    pl = sub.add_parser("plot", help="overlay result CSVs in the paper's layout (CA50, IMEP, SOI, FQ)",
                        description="Overlay closed-loop result CSVs written by 'run' or 'paper'.")
    pl.add_argument("csv", nargs="+", help="result CSV file(s)")
    pl.add_argument("--out", metavar="PNG", help="output PNG (default: beside the first CSV)")
    pl.add_argument("--labels", nargs="+", help="legend labels, one per CSV (default: folder/file names)")
    pl.add_argument("--title", help="figure title")
    pl.set_defaults(func=command)


def command(args) -> int:
    from cosim.tools.plotting import plot_runs

    csvs = [Path(c) for c in args.csv]
    for c in csvs:
        if not c.is_file():
            raise OSError(f"{c}: no such file")
    png = Path(args.out) if args.out else csvs[0].with_name("overlay.png") if len(csvs) > 1 else csvs[0].with_suffix(".png")
    labels = args.labels or [f"{c.parent.name}/{c.stem}" if len(csvs) > 1 else c.stem for c in csvs]
    if len(labels) != len(csvs):
        raise ValueError(f"--labels: {len(labels)} label(s) for {len(csvs)} CSV file(s)")
    print(f"plot: {plot_runs(csvs, png, title=args.title or '', labels=labels)}")
    return EXIT_OK
