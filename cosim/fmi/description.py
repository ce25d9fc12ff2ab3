"""An FMU file before anything of it is loaded: its model description, FMI version and SHA-256."""
from __future__ import annotations

import hashlib
import zipfile
from pathlib import Path

from fmpy import read_model_description


class FMUError(Exception):
    """A failed FMU: unusable file, unknown variable, or a failing FMI call."""


def sha256(path) -> str:
    """SHA-256 of a file (an FMU, a scenario), hex."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def parse_description(path):
    """Model description of any FMU file, or FMUError (one line)."""
    path = Path(path)
    if path.is_dir():
        raise FMUError(f"{path}: a directory, not an FMU file (.fmu)")
    if not path.is_file():
        raise FMUError(f"{path}: no such file")
    if not zipfile.is_zipfile(path):
        raise FMUError(f"{path}: not an FMU (not a zip archive)")
    try:
        return read_model_description(str(path), validate=False)
    except Exception as exc:  # fmpy raises several types for broken archives
        raise FMUError(f"{path}: not a readable FMU: {exc}") from None


#: FMI versions this master runs (co-simulation)
FMI_VERSIONS = ("2.0", "3.0")


def fmi_major(md) -> str:
    """'2' or '3' (or the version text for anything else)."""
    version = str(md.fmiVersion)
    return version[0] if version[:1] in ("2", "3") else version


def read_description(path):
    """Model description of a co-simulation FMI 2.0 or 3.0 FMU, or FMUError (one line)."""
    path = Path(path)
    md = parse_description(path)
    if fmi_major(md) not in ("2", "3"):
        raise FMUError(f"{path}: FMI version {md.fmiVersion} is not supported (FMI 2.0 or 3.0 co-simulation)")
    if md.coSimulation is None:
        raise FMUError(f"{path}: model-exchange-only FMU; a co-simulation FMU is required")
    return md


def fmpy_problems(path) -> list:
    """fmpy's validation of an FMU file (empty list = valid)."""
    from fmpy.validation import validate_fmu

    return list(validate_fmu(str(path)))
