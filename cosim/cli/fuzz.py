"""``rcci-cosim fuzz``: seeded random FMI 2.0 call sequences against an FMU (cosim.tools.fuzz)."""
from __future__ import annotations


def add_parser(sub) -> None:
    from cosim.tools import fuzz

    fz = sub.add_parser(
        "fuzz", help="seeded random FMI 2.0 call sequences against an FMU; exit 1 on a crash, hang or NaN",
        description="Robustness check of any FMI 2.0 co-simulation FMU: legal life cycles with special values, "
                    "odd step sizes, out-of-order calls, unknown value references and wrong types, FMU state at "
                    "odd times, in child processes. Reports per class; saves every failing sequence for "
                    "--replay. Exit 0: no finding; 1: a crash, a hang or a non-finite output after legal "
                    "calls; 2: unusable input.")
    fuzz.add_arguments(fz)
    fz.set_defaults(func=fuzz.command)
