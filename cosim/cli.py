"""Command line: ``rcci-cosim`` (also ``python -m cosim``)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import List, Optional

from cosim import build as build_mod
from cosim.fmu_io import FMUError

EXIT_OK, EXIT_FAIL, EXIT_USAGE = 0, 1, 2


def _build(args) -> int:
    for path in build_mod.build(args.only, Path(args.out)):
        print(f"built {path}")
    return EXIT_OK


def _validate(args) -> int:
    from cosim import contract
    from cosim.fmu_io import read_description

    md = read_description(args.fmu)
    kind = contract.guess_contract(md) if args.contract == "auto" else args.contract
    problems = [f"fmpy: {p}" for p in build_mod.fmpy_problems(args.fmu)]
    problems += [f"{kind} contract: {p}" for p in contract.check(md, kind)]
    for p in problems:
        print(p)
    print(f"{args.fmu}: {len(problems)} problem(s) (fmpy validation + {kind} interface contract)")
    return EXIT_FAIL if problems else EXIT_OK


def ensure_fmus(names, out_dir: Path) -> List[Path]:
    """Paths of our FMUs in ``out_dir``, building those that are missing."""
    missing = [n for n in names if not (out_dir / f"{n}.fmu").is_file()]
    if missing:
        print(f"building {', '.join(missing)} into {out_dir} ...")
        build_mod.build(missing, out_dir)
    return [out_dir / f"{n}.fmu" for n in names]


def _demo(args) -> int:
    from cosim.openloop import run_openloop
    from cosim.plotting import plot_cycles

    plant = Path(args.plant) if args.plant else ensure_fmus(["RCCIEngine"], Path(build_mod.DEFAULT_OUT))[0]
    out = Path(args.out)
    csv = run_openloop(plant, out / "openloop.csv")
    png = plot_cycles(csv, [("CA50",), ("IMEP",), ("T_soc",), ("P_soc",), ("SOI",), ("FQ",)], out / "openloop.png",
                      title=f"Open-loop steps around the operating point ({plant.name})")
    print(f"results: {csv}\nplot:    {png}")
    return EXIT_OK


def _linearize(args) -> int:
    from cosim import linearize as lin

    plant = Path(args.plant) if args.plant else ensure_fmus(["RCCIEngine"], Path(build_mod.DEFAULT_OUT))[0]
    u0 = None if args.soi is None and args.fq is None else [args.soi, args.fq]
    if u0 is not None and None in u0:
        raise ValueError("give both --soi and --fq, or neither")
    model = lin.identify(plant, u0=u0, cycles=args.cycles, seed=args.seed)
    path = lin.write_model(model, args.out)
    print(lin.summary(model))
    print(f"wrote {path}")
    return EXIT_OK


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="rcci-cosim",
        description="FMI co-simulation of RCCI engines with predictive second-order sliding control (PSSC).",
    )
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    b = sub.add_parser("build", help="build our FMUs (default into models/fmu/)")
    b.add_argument("--out", default=str(build_mod.DEFAULT_OUT), help="output folder (default: %(default)s)")
    b.add_argument("--only", nargs="+", metavar="NAME", choices=list(build_mod.SPECS),
                   help=f"build only these ({', '.join(build_mod.SPECS)})")
    b.set_defaults(func=_build)

    v = sub.add_parser("validate", help="fmpy validation plus the interface-contract check; exit 1 on any problem")
    v.add_argument("fmu", help="path of the .fmu")
    v.add_argument("--contract", choices=["auto", "plant", "controller"], default="auto",
                   help="contract to check against (default: guessed from the inputs)")
    v.set_defaults(func=_validate)

    d = sub.add_parser("demo", help="open-loop input steps on the engine FMU: writes a CSV and a plot")
    d.add_argument("--plant", help="engine FMU (default: ours, built if missing)")
    d.add_argument("--out", default="results/demo", help="output folder (default: %(default)s)")
    d.set_defaults(func=_demo)

    li = sub.add_parser("linearize", help="identify the linear design model x(k+1) = A x(k) + B u(k) from an engine FMU")
    li.add_argument("--plant", help="engine FMU (default: ours, built if missing)")
    li.add_argument("--out", default="models/rcci_linear.json", help="output JSON (default: %(default)s)")
    li.add_argument("--soi", type=float, help="operating-point SOI [CAD bTDC] (default: the FMU's start value)")
    li.add_argument("--fq", type=float, help="operating-point FQ [mg/cycle] (default: the FMU's start value)")
    li.add_argument("--cycles", type=int, default=1500, help="excitation cycles (default: %(default)s)")
    li.add_argument("--seed", type=int, default=2018, help="excitation seed (default: %(default)s)")
    li.set_defaults(func=_linearize)
    return p


def main(argv: Optional[List[str]] = None) -> int:
    args = parser().parse_args(argv)
    if not getattr(args, "func", None):
        parser().print_help()
        return EXIT_USAGE
    try:
        return args.func(args)
    except FMUError as exc:  # a failing FMI call has a status; an unusable file or name has none
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_FAIL if getattr(exc, "status", None) is not None else EXIT_USAGE
    except (ValueError, RuntimeError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
