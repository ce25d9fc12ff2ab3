"""``rcci-cosim build --native``: our native (C) FMUs, FMI 2.0 and 3.0, with sources inside.

Each FMU holds ``binaries/linux64`` (gcc) and ``binaries/win64`` (Debian's
``x86_64-w64-mingw32-gcc``, linked statically: no DLL beyond Windows' own) in
FMI 2.0, ``x86_64-linux`` and ``x86_64-windows`` in FMI 3.0, and ``sources/``
(FMI 2.0 ``<SourceFiles>``, FMI 3.0 ``sources/buildDescription.xml``). Its
modelDescription.xml, ``config.h`` and ``variables.c`` are generated from the
variable table the pythonfmu FMU uses (:mod:`fmu_plant.engine_variables`).
Without the cross compiler the win64 binary is skipped (and said so).

Builds are byte-reproducible: the compilers run in a staging folder with
relative file names, the DLL has no link timestamp, and the zip has fixed
timestamps, permissions and a sorted order.
"""
from __future__ import annotations

import hashlib
import platform
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import fmu_common
import fmu_plant
from fmu_common import native_description as nd

DEFAULT_OUT = Path("models") / "fmu" / "native"
LAYER = Path(fmu_common.__file__).parent / "native"
ENGINE = Path(fmu_plant.__file__).parent / "native"
VENDOR = ENGINE / "vendor" / "numpy_random"
MINGW = "x86_64-w64-mingw32-gcc"
#: FMI version -> (layer file, fmpy headers, platform folder per target)
FMI = {
    "2": ("fmi2Functions.c", ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h"),
          {"linux": "linux64", "windows": "win64"}),
    "3": ("fmi3Functions.c", ("fmi3Functions.h", "fmi3FunctionTypes.h", "fmi3PlatformTypes.h"),
          {"linux": f"{platform.machine().lower().replace('amd64', 'x86_64')}-linux", "windows": "x86_64-windows"}),
}
COMMON_FLAGS = ("-std=c99", "-O3", "-Wall", "-Wextra", "-fno-math-errno", "-fno-trapping-math")
SANITIZE_FLAGS = ("-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer", "-g")


@dataclass(frozen=True)
class NativeSpec:
    """A native FMU: its description and its own C files (besides the FMI layer)."""

    model: Callable[[], nd.NativeModel]  # called at build time (start values may need the Python model)
    files: Sequence[Path]  # model C sources and headers, vendored code, licenses
    documentation: Sequence[Path] = ()


def _engine_model() -> nd.NativeModel:
    from fmu_plant import engine_variables as ev

    return nd.NativeModel(ev.MODEL_NAME, ev.DESCRIPTION, ev.AUTHOR, ev.VERSION, ev.VARIABLES, ev.start_values(),
                          ev.INITIAL_DEPENDENCIES, ev.default_experiment(), ())


SPECS: Dict[str, NativeSpec] = {
    "RCCIEngine": NativeSpec(
        _engine_model,
        (ENGINE / "engine.h", ENGINE / "vec_math.h", ENGINE / "engine.c", ENGINE / "engine_fmu.c",
         VENDOR / "numpy_random.h",
         VENDOR / "numpy_random.c", VENDOR / "ziggurat_constants.h", VENDOR / "LICENSE.txt",
         VENDOR / "LICENSE-PCG64.md", VENDOR / "README.md"),
        (Path(fmu_plant.__file__).parent / "MODEL.md",)),
}


def fmpy_headers() -> Path:
    import fmpy

    return Path(fmpy.__file__).parent / "c-code"


def compilers() -> Dict[str, Optional[str]]:
    """target -> compiler on PATH (None if missing)."""
    return {"linux": shutil.which("gcc") or shutil.which("cc"), "windows": shutil.which(MINGW)}


def stage_sources(name: str, fmi_version: str, folder: Path) -> Tuple[nd.NativeModel, List[str]]:
    """Write the FMU's sources/ into ``folder``; returns the model (with its C files) and the C files."""
    spec = SPECS[name]
    layer_c, headers, _ = FMI[fmi_version]
    folder.mkdir(parents=True, exist_ok=True)
    for path in (LAYER / "fmu_model.h", LAYER / "fmu_instance.c", LAYER / layer_c, *spec.files):
        shutil.copyfile(path, folder / path.name)
    for header in headers:
        shutil.copyfile(fmpy_headers() / header, folder / header)
    c_files = sorted([p.name for p in folder.glob("*.c")] + ["variables.c"])
    model = spec.model()
    model = nd.NativeModel(**{**model.__dict__, "sources": tuple(c_files)})
    (folder / "config.h").write_text(nd.config_h(model, fmi_version))
    (folder / "variables.c").write_text(nd.variables_c(model))
    if fmi_version == "3":
        (folder / "buildDescription.xml").write_text(nd.build_description(model, c_files, {}))
    return model, c_files


def compile_binary(sources: Path, c_files: Sequence[str], target: str, compiler: str, out: Path,
                   sanitize: bool = False) -> str:
    """Compile the staged sources into one shared library ``out``; returns the compiler's warnings ("" if
    none), RuntimeError with its output if it fails."""
    flags = list(COMMON_FLAGS)
    if target == "linux":
        flags += ["-shared", "-fPIC", "-fvisibility=hidden"]
        if sanitize:
            flags += SANITIZE_FLAGS
        libs = ["-lm"]
    else:  # mingw: static runtime; stripped, no link timestamp, fixed image base (reproducible)
        flags += ["-shared", "-static", "-static-libgcc", "-s", "-Wl,--no-insert-timestamp",
                  "-Wl,--disable-auto-image-base"]
        libs = []
    out.parent.mkdir(parents=True, exist_ok=True)
    done = subprocess.run([compiler, *flags, "-I.", "-o", str(out.resolve()), *c_files, *libs], cwd=sources,
                          capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"{compiler} ({target}) failed:\n{done.stderr}")
    return done.stderr.strip()


def write_zip(folder: Path, fmu: Path) -> None:
    """Zip ``folder`` into ``fmu`` reproducibly (:func:`cosim.tools.build.write_reproducible_zip`)."""
    from cosim.tools.build import write_reproducible_zip

    write_reproducible_zip(fmu, {p.relative_to(folder).as_posix(): p.read_bytes()
                                 for p in sorted(folder.rglob("*")) if p.is_file()})


def build_native(name: str, fmi_version: str, out: Path, targets: Sequence[str] = ("linux", "windows"),
                 sanitize: bool = False, echo=print) -> Path:
    """Build one native FMU file ``out``; targets without a compiler are skipped (said through ``echo``)."""
    cc = compilers()
    if cc["linux"] is None and "linux" in targets:
        raise RuntimeError("no C compiler (gcc or cc) on PATH: the native FMUs cannot be built")
    _, _, platforms = FMI[fmi_version]
    with tempfile.TemporaryDirectory(prefix=f"rcci_native_{name}_") as tmp:
        root = Path(tmp) / "fmu"
        model, c_files = stage_sources(name, fmi_version, root / "sources")
        description = nd.fmi2_model_description(model) if fmi_version == "2" else nd.fmi3_model_description(model)
        (root / "modelDescription.xml").write_text(description)
        for doc in SPECS[name].documentation:
            (root / "documentation").mkdir(exist_ok=True)
            shutil.copyfile(doc, root / "documentation" / doc.name)
        for target in targets:
            if cc[target] is None:
                echo(f"{name} (FMI {fmi_version}.0): {target} binary skipped: {MINGW} not found "
                     "(Debian: apt-get install gcc-mingw-w64-x86-64)")
                continue
            suffix = ".so" if target == "linux" else ".dll"
            warnings = compile_binary(root / "sources", c_files, target, cc[target],
                                      root / "binaries" / platforms[target] / f"{name}{suffix}", sanitize)
            if warnings:
                echo(f"{name} (FMI {fmi_version}.0, {target}): compiler warnings:\n{warnings}")
        write_zip(root, Path(out))
    return Path(out)


def native_paths(out_dir: Path = DEFAULT_OUT, name: str = "RCCIEngine") -> Dict[str, Path]:
    """FMI version -> where ``build --native`` writes the FMU."""
    out_dir = Path(out_dir)
    return {"2": out_dir / f"{name}.fmu", "3": out_dir / "fmi3" / f"{name}.fmu"}


def build_all(out_dir: Path = DEFAULT_OUT, names: Optional[Sequence[str]] = None, echo=print) -> List[Path]:
    """Every native FMU (default: all of SPECS), FMI 2.0 and 3.0, into ``out_dir``; each is validated."""
    from cosim.tools.build import fmpy_problems

    unknown = [n for n in names or () if n not in SPECS]
    if unknown:
        raise ValueError(f"no native FMU {', '.join(unknown)}; native FMUs: {', '.join(SPECS)}")
    built = []
    for name in names or list(SPECS):
        for version, path in native_paths(out_dir, name).items():
            fmu = build_native(name, version, path, echo=echo)
            problems = fmpy_problems(fmu)
            if problems:
                raise RuntimeError(f"{fmu} does not validate:\n  " + "\n  ".join(problems))
            built.append(fmu)
    return built


def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()
