"""How this machine runs an FMU: its platform's binary, or one compiled once from its sources/ into a cache."""
from __future__ import annotations

import os
import shutil
import tempfile
import zipfile
from pathlib import Path
from typing import List, Sequence

import fmpy
from fmpy import extract, read_model_description

from cosim.fmi.c_build import SourceGroup, c_compiler, compile_binary, fmpy_headers
from cosim.fmi.description import FMUError, fmi_major, read_description, sha256


def cache_root() -> Path:
    """The cache of what rcci-cosim compiles on this machine (``RCCI_COSIM_CACHE``, else ``~/.cache/rcci-cosim``)."""
    return Path(os.environ.get("RCCI_COSIM_CACHE") or os.path.join(os.path.expanduser("~"), ".cache", "rcci-cosim"))


#: compiled source FMUs, one folder per FMU SHA-256
def cache_dir() -> Path:
    return cache_root() / "compiled"


def this_platform(md) -> str:
    """The binaries/ folder an FMU needs for this machine (FMI 2.0 ``linux64``, FMI 3.0 ``x86_64-linux``)."""
    return fmpy.platform if fmi_major(md) == "2" else fmpy.platform_tuple


def binary_platforms(names: Sequence[str]) -> List[str]:
    """Platform folders under binaries/ that hold a file."""
    return sorted({n.split("/")[1] for n in names if n.startswith("binaries/") and n.count("/") >= 2
                   and not n.endswith("/")})


def binary_info(path, md=None) -> dict:
    """How this machine runs the FMU, or FMUError (one line, no status: unusable input).

    ``{"platform": P, "platforms": [...], "compiled_from_sources": False}`` if
    it ships a binary for P; for an FMU with ``sources/`` and no binary for P
    the binary is compiled once per FMU file (SHA-256) into
    :func:`cache_dir` (:func:`_compile_sources`), and ``compiled_from_sources``
    is True with ``cache`` (the folder) and ``compiled_now``. An FMU with neither, or with sources
    but no compiler, is refused naming the platforms it has.
    """
    path = Path(path)
    md = md if md is not None else read_description(path)
    with zipfile.ZipFile(path) as z:
        names = z.namelist()
    plat = this_platform(md)
    ident = md.coSimulation.modelIdentifier
    platforms = binary_platforms(names)
    info = {"platform": plat, "platforms": platforms, "compiled_from_sources": False}
    wanted = f"binaries/{plat}/{ident}{fmpy.sharedLibraryExtension}"
    if wanted in names:
        return info
    others = [n for n in names if n.startswith(f"binaries/{plat}/") and n.endswith(fmpy.sharedLibraryExtension)]
    looked = f"; looked for {wanted} (its model identifier {ident!r})" + (
        f", but binaries/{plat}/ holds {', '.join(others)}: the file name must be the model identifier"
        if others else "")
    has = (", ".join(platforms) or "none") + looked
    sources = any(n.startswith("sources/") and n.endswith((".c", ".cpp", ".cc")) for n in names)
    if not sources:
        raise FMUError(f"{path}: no binary for this platform ({plat}); it has binaries for: {has}, and no "
                       "sources/ to compile")
    folder = cache_dir() / sha256(path)
    info.update(compiled_from_sources=True, cache=str(folder), compiled_now=False)
    if (folder / "binaries" / plat / f"{ident}{fmpy.sharedLibraryExtension}").is_file():
        return info
    cc = c_compiler()
    if cc is None:
        raise FMUError(f"{path}: no binary for this platform ({plat}); it has binaries for: {has}; it ships "
                       "sources/, but no C compiler (cc, gcc, clang or $CC) was found to compile them")
    folder.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=f"{folder.name[:12]}_", dir=folder.parent))
    try:
        extract(str(path), str(work))
        _compile_sources(work, cc, plat, ident)
        try:
            work.rename(folder)  # atomic: another process may have finished first
        except OSError:
            shutil.rmtree(work, ignore_errors=True)
    except Exception as exc:  # compiler errors, unreadable build descriptions
        shutil.rmtree(work, ignore_errors=True)
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise FMUError(f"{path}: no binary for this platform ({plat}); compiling its sources/ failed: {first}") from None
    info["compiled_now"] = True
    return info


def _compile_sources(unzipdir: Path, cc: str, plat: str, ident: str) -> None:
    """Compile an extracted source FMU's C files into ``binaries/<plat>/<ident>.so``.

    The sources, preprocessor definitions and include folders are fmpy's
    reading of the build description (FMI 2.0 ``<SourceFiles>``, FMI 3.0
    ``sources/buildDescription.xml``), one source-file set per
    :class:`~cosim.fmi.c_build.SourceGroup`; the FMI headers are fmpy's
    (``fmpy/c-code``), as in ``fmpy.build.build_platform_binary``. That
    function itself is not used: it needs cmake and refuses a model
    description that does not validate (undefined units, say), which vendor
    FMUs often have.
    """
    md = read_model_description(str(unzipdir), validate=False)
    configs = getattr(md, "buildConfigurations", None) or []
    source_dir = unzipdir / "sources"
    if configs and configs[0].sourceFileSets:
        sets = configs[0].sourceFileSets
    else:  # no build description: every C file in sources/
        sets = [type("S", (), {"sourceFiles": sorted(p.name for p in source_dir.glob("*.c")),
                               "preprocessorDefinitions": [], "includeDirectories": []})()]
    groups = []
    for fs in sets:
        flags = ["-O2", *(f"-I{source_dir / d}" for d in (fs.includeDirectories or []))]
        flags += [f"-D{d.name}" + (f"={d.value}" if d.value is not None else "") for d in fs.preprocessorDefinitions]
        if fs.sourceFiles:
            groups.append(SourceGroup(tuple(fs.sourceFiles), tuple(flags)))
    if not groups:
        raise RuntimeError("sources/ lists no C file to compile")
    library = unzipdir / "binaries" / plat / f"{ident}{fmpy.sharedLibraryExtension}"
    compile_binary(source_dir, groups, "linux", cc, library, include_dirs=[str(fmpy_headers())], export_all=True)
