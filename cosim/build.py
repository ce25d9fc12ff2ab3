"""Build our FMUs with pythonfmu; each bundles all of our code it needs.

An FMU's ``resources/`` holds its pythonfmu script, the packages it imports
(``fmu_common`` plus its own), and a ``requirements.txt`` of third-party
packages (``pythonfmu deploy -f X.fmu`` installs them into the host Python).
The modelDescription.xml is made complete by :class:`fmu_common.CycleSlave`
at build time; every build is checked with ``fmpy`` validation afterwards.
"""
from __future__ import annotations

import importlib
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, List, Optional, Sequence

DEFAULT_OUT = Path("models") / "fmu"


@dataclass(frozen=True)
class FMUSpec:
    """What goes into one FMU."""

    name: str  # model identifier and file stem
    package: str  # our package holding the script
    script: str  # pythonfmu script inside ``package`` (unique module name)
    bundled: Sequence[str]  # our packages copied into resources/
    requirements: Sequence[str]  # third-party packages for the host Python
    documentation: Optional[str] = None  # file in ``package`` copied to documentation/


CONTROLLER_REQUIREMENTS = ("numpy>=1.24", "scipy>=1.11", "qpsolvers>=4.3", "daqp>=0.5", "clarabel>=0.7")

SPECS = {
    spec.name: spec
    for spec in (
        FMUSpec("RCCIEngine", "fmu_plant", "rcci_engine_fmu.py", ("fmu_common", "fmu_plant"),
                ("numpy>=1.24",), "MODEL.md"),
        *(FMUSpec(name, "fmu_controller", script, ("fmu_common", "fmu_controller"), CONTROLLER_REQUIREMENTS)
          for name, script in (("PSSC", "pssc_fmu.py"), ("DSMC", "dsmc_fmu.py"))),
    )
}


def package_dir(package: str) -> Path:
    return Path(importlib.import_module(package).__file__).parent


def build_fmu(spec: FMUSpec, out_dir: Path = DEFAULT_OUT) -> Path:
    """Build one FMU into ``out_dir``; raise RuntimeError if it does not validate."""
    from pythonfmu.builder import FmuBuilder

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=f"rcci_build_{spec.name}_") as tmp:
        stage = Path(tmp)
        project_files: List[Path] = []
        for package in spec.bundled:
            target = stage / "bundle" / package
            shutil.copytree(package_dir(package), target,
                            ignore=shutil.ignore_patterns("__pycache__", "*.pyc", spec.script))
            project_files.append(target)
        requirements = stage / "bundle" / "requirements.txt"
        requirements.write_text("".join(f"{r}\n" for r in spec.requirements))
        project_files.append(requirements)
        script = stage / spec.script
        shutil.copy2(package_dir(spec.package) / spec.script, script)
        documentation = None
        if spec.documentation:
            documentation = stage / "documentation"
            documentation.mkdir()
            shutil.copy2(package_dir(spec.package) / spec.documentation, documentation)
        fmu = FmuBuilder.build_FMU(script, dest=out_dir / f"{spec.name}.fmu",
                                   project_files=project_files, documentation_folder=documentation)
    problems = fmpy_problems(fmu)
    if problems:
        raise RuntimeError(f"{fmu} does not validate:\n  " + "\n  ".join(problems))
    return Path(fmu)


def build(names: Optional[Iterable[str]] = None, out_dir: Path = DEFAULT_OUT) -> List[Path]:
    """Build the named FMUs (default: all) into ``out_dir``."""
    names = list(names) if names else list(SPECS)
    unknown = [n for n in names if n not in SPECS]
    if unknown:
        raise ValueError(f"unknown FMU {', '.join(unknown)}; known: {', '.join(SPECS)}")
    return [build_fmu(SPECS[n], out_dir) for n in names]


def fmpy_problems(path) -> List[str]:
    """fmpy's validation of an FMU file (empty list = valid)."""
    from fmpy.validation import validate_fmu

    return list(validate_fmu(str(path)))
