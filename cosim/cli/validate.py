"""``rcci-cosim validate``: fmpy validation plus the interface-contract check of one FMU."""
from __future__ import annotations

from cosim.cli.common import add_loop_options
from cosim.runtime.exits import EXIT_FAIL, EXIT_OK


def add_parser(sub) -> None:
    v = sub.add_parser("validate", help="fmpy validation plus the interface-contract check; exit 1 on any problem")
    v.add_argument("fmu", help="path of the .fmu")
    v.add_argument("--contract", choices=["auto", "plant", "controller"], default="auto",
                   help="contract to check against (default: guessed from the inputs, through the map)")
    add_loop_options(v, "map")
    v.set_defaults(func=command)


def command(args) -> int:
    from cosim.loop.contract import check_fmu
    from cosim.loop.scenario import load_map

    check = check_fmu(args.fmu, args.contract, load_map(args.map) if args.map else None)
    for line in check.notes + check.problems:
        print(line)
    via = f", through {args.map}" if args.map else ""
    print(f"{args.fmu}: {len(check.problems)} problem(s) (fmpy validation + {check.contract} interface contract{via})")
    return EXIT_OK if check.ok else EXIT_FAIL
