"""``rcci-cosim build``: build our FMUs, PSSC and DSMC designed on another engine's model, or our native FMUs."""
from __future__ import annotations

from pathlib import Path

from cosim.cli.common import add_loop_options
from cosim.runtime.exits import EXIT_OK
from cosim.tools import build as build_mod


def add_parser(sub) -> None:
    b = sub.add_parser("build", help="build our FMUs (default into models/fmu/); --model: PSSC, DSMC and PSSC+ "
                       "designed on another engine's model")
    b.add_argument("--out", help=f"output folder (default: {build_mod.DEFAULT_OUT}, with --model "
                   f"{build_mod.DEFAULT_OUT}/<model stem>)")
    controllers = ", ".join(build_mod.OUR_CONTROLLERS.values())
    b.add_argument("--only", nargs="+", metavar="NAME", choices=list(build_mod.SPECS),
                   help=f"build only these ({', '.join(build_mod.SPECS)}; with --model: {controllers})")
    b.add_argument("--model", metavar="MODEL.json",
                   help=f"design model (from `rcci-cosim linearize`): build the controller FMUs ({controllers}) on it, "
                        "with its operating point, bounds and terminal set; the FMU description names the model "
                        "and engine")
    b.add_argument("--native", action="store_true",
                   help="build our native (C) FMUs instead (RCCIEngine, PSSC, DSMC, PSSCplus): FMI 2.0 into <out>/ "
                        "and FMI 3.0 into <out>/fmi3/ (default out: models/fmu/native), with linux64 and win64 "
                        "binaries and their sources; with --model or --set the controllers only")
    add_loop_options(b, "set", set=dict(help="with --native: a native controller variant, its parameter NAME "
                                             "(fixed at build: a constant in the FMU) at VALUE, e.g. --set "
                                             "controller.FQ_min=19 (repeatable)"))
    b.set_defaults(func=command)


def command(args) -> int:
    if args.set and not args.native:
        raise ValueError("--set with build: only with --native (a native controller variant); the Python FMUs "
                         "take their parameters at run time (rcci-cosim run --set)")
    if args.native:
        from cosim.loop.scenario import parse_overrides
        from cosim.tools import native_build

        overrides = parse_overrides(args.set)
        if overrides["plant"]:
            raise ValueError(f"--set plant.{next(iter(overrides['plant']))}: the native engine has no build "
                             "settings (set its parameters at run time: rcci-cosim run --set plant.NAME=VALUE)")
        paths = native_build.build_all(Path(args.out) if args.out else native_build.DEFAULT_OUT, args.only,
                                       settings=overrides["controller"] or None,
                                       model=Path(args.model) if args.model else None)
    elif args.model:
        others = [n for n in args.only or () if n not in build_mod.OUR_CONTROLLERS.values()]
        if others:
            raise ValueError(f"--only {' '.join(others)} with --model: a design model makes controllers only "
                             f"({', '.join(build_mod.OUR_CONTROLLERS.values())})")
        paths = build_mod.build_for_model(args.model, Path(args.out) if args.out else None,
                                          args.only or tuple(build_mod.OUR_CONTROLLERS))
    else:
        paths = build_mod.build(args.only, Path(args.out or build_mod.DEFAULT_OUT))
    for path in paths:
        print(f"built {path}")
    return EXIT_OK
