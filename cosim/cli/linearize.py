"""``rcci-cosim linearize``: identify the linear design model from an engine FMU."""
from __future__ import annotations

import sys

from cosim.cli.common import add_loop_options
from cosim.runtime.exits import EXIT_OK
from cosim.tools import build as build_mod


def add_parser(sub) -> None:
    li = sub.add_parser("linearize", help="identify the linear design model x(k+1) = A x(k) + B u(k) from an engine FMU")
    add_loop_options(li, "plant")
    li.add_argument("--out", metavar="FILE", help="output JSON (default: <plant file stem>_linear.json in the current "
                    "folder); an existing file is not overwritten without --force")
    li.add_argument("--force", action="store_true", help="overwrite the output file if it exists")
    add_loop_options(li, "strict", "map", notes={"map": "its [plant] table"})
    li.add_argument("--soi", type=float, help="operating-point SOI [CAD bTDC] (default: the FMU's start value)")
    li.add_argument("--fq", type=float, help="operating-point FQ [mg/cycle] (default: the FMU's start value)")
    li.add_argument("--cycles", type=int, default=1500,
                    help="excitation cycles, at least 100 (a third is held out; default: %(default)s)")
    li.add_argument("--amplitude-soi", type=float, metavar="CAD",
                    help="excitation amplitude of SOI around the operating point (default: 6 CAD)")
    li.add_argument("--amplitude-fq", type=float, metavar="MG",
                    help="excitation amplitude of FQ (default: 2 mg); a controller built on the model gets the "
                         "input box u0 +- 3 x the amplitudes")
    li.add_argument("--seed", type=int, default=2018, help="excitation seed, an integer >= 0 (default: %(default)s)")
    li.set_defaults(func=command)


def command(args) -> int:
    from cosim.runtime import isolation
    from cosim.tools import linearize as lin

    plant = build_mod.plant_fmu(args.plant)
    u0 = None if args.soi is None and args.fq is None else [args.soi, args.fq]
    if u0 is not None and None in u0:
        raise ValueError("give both --soi and --fq, or neither")
    from cosim.loop.scenario import load_map

    out = lin.check_out(args.out or lin.default_out(plant), args.force)  # before the long identification
    # an unusable map or plant: exit 2 before a worker starts; its warnings (a variable without a unit) first
    for line in lin.plant_side(plant, load_map(args.map).get("plant", {}) if args.map else None, args.strict).warnings:
        print(line, file=sys.stderr)
    amplitudes = {k: v for k, v in (("amplitude_SOI", args.amplitude_soi), ("amplitude_FQ", args.amplitude_fq))
                  if v is not None}
    model = isolation.call(lin.identify, {"plant_path": plant, "u0": u0, "cycles": args.cycles,
                                                        "seed": args.seed, "map_file": args.map, **amplitudes},
                           {"plant": plant})
    path = lin.write_model(model, out, args.force)
    print(lin.summary(model))
    print(f"wrote {path}")
    return EXIT_OK
