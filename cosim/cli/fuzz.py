"""``rcci-cosim fuzz``: seeded random FMI 2.0 call sequences against an FMU (cosim.tools.fuzz)."""
from __future__ import annotations

import argparse
import math
import signal
import sys
from pathlib import Path

from cosim.loop.progress import Progress
from cosim.runtime.exits import EXIT_FAIL, EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE


def add_parser(sub) -> None:
    fz = sub.add_parser(
        "fuzz", help="seeded random FMI 2.0 call sequences against an FMU; exit 1 on a crash, hang or NaN",
        description="Robustness check of any FMI 2.0 co-simulation FMU: legal life cycles with special values, "
                    "odd step sizes, out-of-order calls, unknown value references and wrong types, FMU state at "
                    "odd times, in child processes. Reports per class; saves every failing sequence for "
                    "--replay. Exit 0: no finding; 1: a crash, a hang or a non-finite output after legal "
                    "calls; 2: unusable input.")
    add_arguments(fz)
    fz.set_defaults(func=command)


def add_arguments(ap: argparse.ArgumentParser) -> None:
    """The options of ``rcci-cosim fuzz``."""
    ap.add_argument("fmu", help="a co-simulation FMU (FMI 2.0)")
    ap.add_argument("--map", help="connection map (TOML): names the engine-speed parameter N_e, whose cycle "
                                  "(120/N_e s) scales the step sizes; else the default experiment's step")
    ap.add_argument("--sequences", type=int, default=2000, help="number of call sequences (default 2000)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the sequences (default 0)")
    ap.add_argument("--timeout", type=float, default=30.0,
                    help="seconds one FMI call may take before it counts as a hang (default 30; 0 = none)")
    ap.add_argument("--out", help="folder for failing sequences and fuzz.json (default results/fuzz/<FMU>)")
    ap.add_argument("--replay", metavar="FILE", help="run one saved sequence and print every call")


def command(args) -> int:
    """``rcci-cosim fuzz``: exit 0 no finding, 1 a crash, hang or non-finite output, 2 unusable input."""
    from cosim.fmi.fmu_io import FMUError
    from cosim.loop.scenario import ScenarioError, load_map
    from cosim.tools.fuzz import format_report, fuzz, read_fmi2, replay

    try:
        read_fmi2(args.fmu)
        cmap = load_map(args.map) if args.map else None
    except (FMUError, ScenarioError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if args.sequences < 1 or not (args.timeout >= 0 and math.isfinite(args.timeout)):
        print(f"error: --sequences must be >= 1 and --timeout >= 0 (got {args.sequences}, {args.timeout})",
              file=sys.stderr)
        return EXIT_USAGE
    if args.replay:
        if not Path(args.replay).is_file():
            print(f"error: {args.replay}: no such file", file=sys.stderr)
            return EXIT_USAGE
        return EXIT_FAIL if replay(args.fmu, args.replay, args.timeout) != "done" else EXIT_OK
    out = Path(args.out) if args.out else Path("results") / "fuzz" / Path(args.fmu).stem
    bar = Progress(args.sequences, f"fuzz {Path(args.fmu).name}", after=0.0, unit="sequences")
    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        r = fuzz(args.fmu, sequences=args.sequences, seed=args.seed, timeout=args.timeout, out_dir=out, cmap=cmap,
                 progress=bar)
    finally:
        signal.signal(signal.SIGTERM, previous)
    bar.close()
    print(format_report(r))
    print(f"summary:  {out / 'fuzz.json'}")
    return EXIT_FAIL if r.failed else (EXIT_INTERRUPTED if r.interrupted else EXIT_OK)


def _interrupt(signum, frame):
    raise KeyboardInterrupt
