"""Our FMU builds are byte-reproducible: the same sources give the same file, so the same SHA-256 and
campaign job ids."""
from __future__ import annotations

import re
import uuid
import zipfile

from cosim.fmi.fmu_io import sha256
from cosim.tools.build import ZIP_EPOCH, build, build_variant


def _guid(fmu) -> str:
    return re.search(r'guid="([^"]*)"', zipfile.ZipFile(fmu).read("modelDescription.xml").decode()).group(1)


def test_a_rebuild_gives_the_same_bytes_and_guid(built, tmp_path):
    first = built("DSMC")
    again = build(["DSMC"], tmp_path)[0]
    assert sha256(again) == sha256(first)
    assert uuid.UUID(_guid(first)).version == 5
    with zipfile.ZipFile(first) as z:
        infos = z.infolist()
        assert [i.filename for i in infos] == sorted(i.filename for i in infos)
        assert {i.date_time for i in infos} == {ZIP_EPOCH}
        assert b"generationDateAndTime" not in z.read("modelDescription.xml")


def test_other_content_gives_another_guid(built, tmp_path):
    variant = build_variant("DSMC", tmp_path, {"N": 7})
    assert _guid(variant) != _guid(built("DSMC")) and sha256(variant) != sha256(built("DSMC"))


def test_every_file_a_native_build_reads_is_package_data():
    """An installed rcci-cosim (`pip install .`, the README's first command) builds our native FMUs: every
    source file their build copies is matched by pyproject's package-data (setuptools' globs: '*' within
    one folder)."""
    import tomllib
    from pathlib import Path, PurePosixPath

    from cosim.tools import native_build as nb

    root = Path(__file__).resolve().parents[1]
    patterns = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    files = [p for spec in nb.SPECS.values() for p in spec.files.values()]
    files += [nb.LAYER / name for name in ("fmu_model.h", "fmu_instance.c", "fmi2Functions.c", "fmi3Functions.c")]
    missing = []
    for path in files:
        package, *rest = Path(path).resolve().relative_to(root).parts
        rel = PurePosixPath(*rest)
        if not any(len(rel.parts) == len(PurePosixPath(p).parts) and rel.match(p) for p in patterns.get(package, ())):
            missing.append(f"{package}/{rel}")
    assert not missing, missing
