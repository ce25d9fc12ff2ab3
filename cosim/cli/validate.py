"""``rcci-cosim validate``: fmpy validation plus the interface-contract check of one FMU."""
from __future__ import annotations

from cosim.runtime.exits import EXIT_FAIL, EXIT_OK
from cosim.tools import build as build_mod


def add_parser(sub) -> None:
    v = sub.add_parser("validate", help="fmpy validation plus the interface-contract check; exit 1 on any problem")
    v.add_argument("fmu", help="path of the .fmu")
    v.add_argument("--contract", choices=["auto", "plant", "controller"], default="auto",
                   help="contract to check against (default: guessed from the inputs, through the map)")
    v.add_argument("--map", metavar="FILE", help="connection map (TOML) from contract names to the FMU's names, "
                   "as for run")
    v.set_defaults(func=command)


def command(args) -> int:
    from cosim.loop import contract
    from cosim.fmi.fmu_io import binary_info, fmi_major, parse_description
    from cosim.loop.scenario import load_map
    from cosim.fmi.units import undefined_common_unit

    md = parse_description(args.fmu)  # unreadable: exit 2; a wrong FMI version is a problem below
    cmap = load_map(args.map) if args.map else {}
    kind = contract.guess_contract(md, cmap) if args.contract == "auto" else args.contract
    fmpy_found = build_mod.fmpy_problems(args.fmu)
    notes = [f"note: fmpy: {p} (read as the common unit {undefined_common_unit(p)!r}, see cosim/fmi/units.py)"
             for p in fmpy_found if undefined_common_unit(p)]
    problems = [f"fmpy: {p}" for p in fmpy_found if not undefined_common_unit(p)]
    problems += [f"{kind} contract: {p}" for p in contract.interface_problems(md, kind, cmap.get(kind))]
    if md.coSimulation is not None and fmi_major(md) in ("2", "3"):
        info = binary_info(args.fmu, md)  # no binary for this platform and no way to compile one: exit 2
        if info["compiled_from_sources"]:
            notes.append(f"note: no {info['platform']} binary shipped; compiled from its sources/ into {info['cache']}")
    notes += [f"warning: {kind} contract: {w}" for w in contract.map_key_warnings(kind, cmap.get(kind))]
    if not problems:
        found = contract.conversions(md, kind, cmap.get(kind))
        notes += [f"warning: {kind} contract: {w}" for w in contract.unit_assumptions(found, cmap.get(kind))]
        for port, c in found.items():
            if c.source in ("units", "map"):
                notes.append(f"unit conversion: {port} [{c.contract_unit}] = {c.scale:g} * FMU [{c.fmu_unit}]"
                             + (f" + {c.offset:g}" if c.offset else "") + f" ({'from the map' if c.source == 'map' else 'by unit meaning'})")
    for line in notes + problems:
        print(line)
    via = f", through {args.map}" if args.map else ""
    print(f"{args.fmu}: {len(problems)} problem(s) (fmpy validation + {kind} interface contract{via})")
    return EXIT_FAIL if problems else EXIT_OK
