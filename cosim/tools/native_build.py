"""``rcci-cosim build --native``: our native (C) FMUs, FMI 2.0 and 3.0, with sources inside.

The engine (``RCCIEngine``) and the controllers (``PSSC``, ``DSMC``, ``PSSCplus``: the online law of
``fmu_controller/native`` on the vendored DAQP, with its design generated at build time by
:mod:`fmu_controller.native_design`). Each FMU holds ``binaries/linux64`` (gcc) and ``binaries/win64``
(Debian's ``x86_64-w64-mingw32-gcc``, linked statically: no DLL beyond Windows' own) in FMI 2.0,
``x86_64-linux`` and ``x86_64-windows`` in FMI 3.0, and ``sources/`` (FMI 2.0 ``<SourceFiles>``, FMI 3.0
``sources/buildDescription.xml`` with one source-file set per compiler-flag group). Its
modelDescription.xml, ``config.h`` and ``variables.c`` are generated from the variable table the pythonfmu
FMU uses (:mod:`fmu_plant.engine_variables`, :mod:`fmu_controller.controller_variables`). Without the cross
compiler the win64 binary is skipped (and said so).

A controller's design is fixed at build: its parameters that change the design are constants in the
modelDescription (:func:`fixed_parameters`); ``settings`` build another variant, ``model`` builds it on a
foreign engine's linear model (:func:`build_all`).

Builds are byte-reproducible: the compilers run in a staging folder with relative file names, the DLL has
no link timestamp, and the zip has fixed timestamps, permissions and a sorted order.
"""
from __future__ import annotations

import hashlib
import platform
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, List, Mapping, Optional, Sequence, Tuple

import fmu_common
import fmu_controller
import fmu_plant
from cosim.fmi.c_build import MINGW, SourceGroup, compile_binary, compilers, fmpy_headers
from fmu_common import native_description as nd

DEFAULT_OUT = Path("models") / "fmu" / "native"
LAYER = Path(fmu_common.__file__).parent / "native"
ENGINE = Path(fmu_plant.__file__).parent / "native"
VENDOR = ENGINE / "vendor" / "numpy_random"
CONTROLLER = Path(fmu_controller.__file__).parent / "native"
DAQP = CONTROLLER / "vendor" / "daqp"
#: FMI version -> (layer file, fmpy headers, platform folder per target)
FMI = {
    "2": ("fmi2Functions.c", ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h"),
          {"linux": "linux64", "windows": "win64"}),
    "3": ("fmi3Functions.c", ("fmi3Functions.h", "fmi3FunctionTypes.h", "fmi3PlatformTypes.h"),
          {"linux": f"{platform.machine().lower().replace('amd64', 'x86_64')}-linux", "windows": "x86_64-windows"}),
}
COMMON_FLAGS = ("-std=c99", "-O3", "-Wall", "-Wextra", "-fno-math-errno", "-fno-trapping-math")
#: the controller law's (rcci_law.c): C99, no FMA contraction (its arithmetic is numpy's operation by operation)
LAW_FLAGS = ("-std=c99", "-O3", "-Wall", "-Wextra", "-ffp-contract=off", "-fno-math-errno")
#: the vendored DAQP's: the floating-point flags of the ``daqp`` wheel (its ``setup.py``), so that the native and
#: the Python PSSC take the same DAQP iterations
DAQP_FLAGS = ("-O3", "-DPROFILING", "-fassociative-math", "-fno-signed-zeros", "-fno-trapping-math",
              "-D_POSIX_C_SOURCE=199309L")


@dataclass(frozen=True)
class NativeSpec:
    """A native FMU: its description, its own files (besides the FMI layer) and how they are compiled."""

    #: (settings, model JSON path) -> its description; called at build time (start values need Python)
    model: Callable[[Mapping[str, object], Optional[Path]], nd.NativeModel]
    files: Mapping[str, Path]  # path inside sources/ -> file to copy (C sources, headers, vendored code, licences)
    documentation: Sequence[Path] = ()
    #: C files compiled with other flags than COMMON_FLAGS (the rest, FMI layer included, take COMMON_FLAGS)
    groups: Sequence[SourceGroup] = ()
    #: writes generated sources into sources/ (settings, model JSON path, folder)
    generate: Optional[Callable[[Mapping[str, object], Optional[Path], Path], None]] = None
    include_dirs: Sequence[str] = field(default_factory=tuple)  # inside sources/, besides "."


def _engine_model(settings: Mapping[str, object], model: Optional[Path]) -> nd.NativeModel:
    from fmu_plant import engine_variables as ev

    if settings or model is not None:
        raise ValueError("the native RCCIEngine has no build settings or design model (set its parameters at run "
                         "time)")
    return nd.NativeModel(ev.MODEL_NAME, ev.DESCRIPTION, ev.AUTHOR, ev.VERSION, ev.VARIABLES, ev.start_values(),
                          ev.INITIAL_DEPENDENCIES, ev.default_experiment(), ())


def _flat(paths: Sequence[Path]) -> Dict[str, Path]:
    return {p.name: p for p in paths}


def _controller_spec(name: str) -> NativeSpec:
    daqp = {f"daqp/{p.relative_to(DAQP).as_posix()}": p for p in sorted(DAQP.rglob("*")) if p.is_file()}
    daqp_headers = tuple(k for k in sorted(daqp) if k.endswith(".h"))
    return NativeSpec(
        lambda settings, model: controller_model(name, settings, model),
        {**_flat([CONTROLLER / "controller_fmu.c", CONTROLLER / "rcci_law.c", CONTROLLER / "rcci_law.h"]), **daqp},
        groups=(SourceGroup(("rcci_law.c",), LAW_FLAGS, ("rcci_law.h", *daqp_headers)),
                SourceGroup(tuple(k for k in sorted(daqp) if k.endswith(".c")), DAQP_FLAGS, daqp_headers)),
        generate=lambda settings, model, folder: write_controller_design(name, settings, model, folder),
        include_dirs=("daqp/include",))


SPECS: Dict[str, NativeSpec] = {
    "RCCIEngine": NativeSpec(
        _engine_model,
        _flat([ENGINE / "engine.h", ENGINE / "vec_math.h", ENGINE / "engine.c", ENGINE / "engine_fmu.c",
               VENDOR / "numpy_random.h", VENDOR / "numpy_random.c", VENDOR / "ziggurat_constants.h",
               VENDOR / "LICENSE.txt", VENDOR / "LICENSE-PCG64.md", VENDOR / "README.md"]),
        (Path(fmu_plant.__file__).parent / "MODEL.md",)),
    **{name: _controller_spec(name) for name in ("PSSC", "DSMC", "PSSCplus")},
}


# -- controllers: the design fixed at build ----------------------------------------------------------
def _design_model(model: Optional[Path]):
    """The linear design model: ours (fmu_controller/data), or the JSON file ``model`` with its source recorded
    (file name and SHA-256, as ``build --model`` records it)."""
    from fmu_controller.controller_variables import DESIGN_MODEL_FILE
    from fmu_controller.linear_model import LinearModel, read_model_file

    if model is None:
        return LinearModel.from_json(Path(fmu_controller.__file__).parent / "data" / DESIGN_MODEL_FILE)
    path = Path(model)
    data = dict(read_model_file(path), design_source={"file": path.name, "sha256": sha256(path)})
    return LinearModel.from_dict(data)


def _typed(variable, value):
    """A build setting as its variable's type; ValueError naming it if it is not one."""
    name = variable.name
    try:
        if variable.type == "Boolean":
            if isinstance(value, str) and value.strip().lower() in ("true", "false", "1", "0"):
                return value.strip().lower() in ("true", "1")
            if isinstance(value, (bool, int)) and value in (0, 1):
                return bool(value)
            raise ValueError
        if variable.type == "Integer":
            number = float(value)
            if isinstance(value, bool) or number != int(number):
                raise ValueError
            return int(number)
        if variable.type == "Real":
            if isinstance(value, bool):
                raise ValueError
            return float(value)
        return str(value)
    except (TypeError, ValueError):
        raise ValueError(f"controller.{name} = {value!r}: not a {variable.type}") from None


def controller_design(name: str, settings: Mapping[str, object] = None, model: Optional[Path] = None):
    """(design model, ControllerSettings, FMU parameter values) of the native controller ``name`` built with
    ``settings`` (FMU parameter names, see :func:`build_all`) on ``model``; ValueError naming a bad setting,
    a setting the native law does not implement (``objective = "socp"``) or a model no controller can be
    designed on."""
    from fmu_controller.controller_variables import (CONTROLLERS, default_settings, settings_from_parameters,
                                                     start_values, variables)
    from fmu_controller.native_design import check_native

    kind = CONTROLLERS[name]
    lm = _design_model(model)
    table = {v.name: v for v in variables(lm) if v.causality == "parameter"}
    unknown = sorted(set(settings or {}) - set(table))
    if unknown:
        raise ValueError(f"{name}: no parameter {', '.join(unknown)}; its parameters: {', '.join(table)}")
    defaults = start_values(lm, default_settings(lm, kind.preset))
    values = {n: defaults[n] for n in table}
    values.update({n: _typed(table[n], v) for n, v in (settings or {}).items()})
    s = settings_from_parameters(lm, kind.law, values)
    s.validate()
    check_native(s, lm)
    return lm, s, values


def controller_model(name: str, settings: Mapping[str, object], model: Optional[Path]) -> nd.NativeModel:
    """The native controller's description: the table with the design parameters fixed at build."""
    from fmu_controller.controller_variables import (AUTHOR, CONTROLLERS, VERSION, design_description,
                                                     native_variables, start_values)

    lm, s, values = controller_design(name, settings, model)
    starts = {**start_values(lm, s, float(values["N_e"])), **values}
    period = 120.0 / float(values["N_e"])
    text = design_description(CONTROLLERS[name].description, lm) + "; native C law on DAQP, design fixed at build"
    return nd.NativeModel(name, text, AUTHOR, VERSION, native_variables(lm), starts, (),
                          {"start_time": 0.0, "stop_time": 100 * period, "step_size": period}, ())


def build_command(settings: Mapping[str, object] = None, model: Optional[Path] = None) -> str:
    """The command that builds the native controllers with ``settings`` on ``model`` (a variant's hint)."""
    parts = ["rcci-cosim build --native"]
    if model is not None:
        parts.append(f"--model {Path(model).name}")
    for key, value in sorted((settings or {}).items()):
        text = ("true" if value else "false") if isinstance(value, bool) else str(value)
        parts.append(f"--set controller.{key}={text}")
    return " ".join(parts)


def write_controller_design(name: str, settings: Mapping[str, object], model: Optional[Path], folder: Path) -> None:
    """``design.h``/``design.c`` (:func:`fmu_controller.native_design.write_design`) and ``build_info.h``
    (the build command of this variant) into ``folder``."""
    from fmu_controller.controller import CycleController
    from fmu_controller.native_design import write_design

    lm, s, _ = controller_design(name, settings, model)
    write_design(CycleController(lm, s), folder, "design")
    command = build_command(settings, model).replace("\\", "\\\\").replace('"', '\\"')
    (folder / "build_info.h").write_text(
        "/* Generated by cosim/tools/native_build.py: how this FMU was built (the hint of a refused constant) */\n"
        "#ifndef BUILD_INFO_H\n#define BUILD_INFO_H\n\n"
        f'#define RCCI_BUILD_COMMAND "{command}"\n\n#endif\n')


def fixed_parameters(name: str, model: Optional[Path] = None) -> set:
    """The parameters of the native controller ``name`` (PSSC, DSMC, PSSCplus) fixed at build (constants in its
    modelDescription: a variant is another build, :func:`build_all` ``settings``), on our design model or the
    JSON file ``model`` (its number of ``process_std[j]``). The other parameters (``N_e``, ``delay_cycles``,
    ``preview``) are set at run time."""
    from fmu_controller.controller_variables import native_variables

    if name not in SPECS or name == "RCCIEngine":
        raise ValueError(f"no native controller {name!r}; native controllers: PSSC, DSMC, PSSCplus")
    return {v.name for v in native_variables(_design_model(model)) if v.constant}


def stage_sources(name: str, fmi_version: str, folder: Path, settings: Mapping[str, object] = None,
                  model: Optional[Path] = None) -> Tuple[nd.NativeModel, List[SourceGroup]]:
    """Write the FMU's sources/ into ``folder``; returns the model (with its C files) and the source groups
    (the first: every C file not in the spec's groups, compiled with COMMON_FLAGS)."""
    spec = SPECS[name]
    layer_c, headers, _ = FMI[fmi_version]
    folder.mkdir(parents=True, exist_ok=True)
    files = {**_flat([LAYER / "fmu_model.h", LAYER / "fmu_instance.c", LAYER / layer_c]), **spec.files,
             **{h: fmpy_headers() / h for h in headers}}
    for dest, path in files.items():
        (folder / dest).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(path, folder / dest)
    model_ = spec.model(settings or {}, model)
    if spec.generate is not None:
        spec.generate(settings or {}, model, folder)
    c_files = sorted({*(p.relative_to(folder).as_posix() for p in folder.rglob("*.c")), "variables.c"})
    grouped = {f for g in spec.groups for f in g.files}
    groups = [SourceGroup(tuple(f for f in c_files if f not in grouped), COMMON_FLAGS), *spec.groups]
    model_ = nd.NativeModel(**{**model_.__dict__, "sources": tuple(c_files)})
    (folder / "config.h").write_text(nd.config_h(model_, fmi_version))
    (folder / "variables.c").write_text(nd.variables_c(model_))
    if fmi_version == "3":
        (folder / "buildDescription.xml").write_text(nd.build_description(
            model_, [(g.files, " ".join(g.flags)) for g in groups], (".", *spec.include_dirs)))
    return model_, groups


def write_zip(folder: Path, fmu: Path) -> None:
    """Zip ``folder`` into ``fmu`` reproducibly (:func:`cosim.tools.build.write_reproducible_zip`)."""
    from cosim.tools.build import write_reproducible_zip

    write_reproducible_zip(fmu, {p.relative_to(folder).as_posix(): p.read_bytes()
                                 for p in sorted(folder.rglob("*")) if p.is_file()})


def build_native(name: str, fmi_version: str, out: Path, targets: Sequence[str] = ("linux", "windows"),
                 sanitize: bool = False, echo=print, settings: Mapping[str, object] = None,
                 model: Optional[Path] = None) -> Path:
    """Build one native FMU file ``out`` (a controller with ``settings`` on ``model``, see :func:`build_all`);
    targets without a compiler are skipped (said through ``echo``)."""
    cc = compilers()
    if cc["linux"] is None and "linux" in targets:
        raise RuntimeError("no C compiler (cc, gcc, clang or $CC) on PATH: the native FMUs cannot be built")
    _, _, platforms = FMI[fmi_version]
    with tempfile.TemporaryDirectory(prefix=f"rcci_native_{name}_") as tmp:
        root = Path(tmp) / "fmu"
        model_, groups = stage_sources(name, fmi_version, root / "sources", settings, model)
        description = nd.fmi2_model_description(model_) if fmi_version == "2" else nd.fmi3_model_description(model_)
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
            warnings = compile_binary(root / "sources", groups, target, cc[target],
                                      root / "binaries" / platforms[target] / f"{name}{suffix}", sanitize,
                                      SPECS[name].include_dirs)
            if warnings:
                echo(f"{name} (FMI {fmi_version}.0, {target}): compiler warnings:\n{warnings}")
        write_zip(root, Path(out))
    return Path(out)


def law_library(designs: Sequence[Path], out: Path, main: Sequence[Path] = (), compiler: Optional[str] = None) -> Path:
    """The controller law alone (``rcci_law.c`` on the vendored DAQP, staged and compiled as the controller FMUs'
    sources are: their source groups, flags and include folders) linked with the generated design sources
    ``designs`` (:func:`fmu_controller.native_design.write_design`, each with its header beside it) into the
    shared library ``out`` (its symbols exported, for ctypes), or into a program if ``main`` names C sources with
    a ``main`` function. The law's and DAQP's objects are compiled once per process."""
    compiler = compiler or compilers()["linux"]
    if compiler is None:
        raise RuntimeError("no C compiler (cc, gcc, clang or $CC) on PATH: the native law cannot be built")
    spec = SPECS["PSSC"]                 # every controller FMU holds the same law and DAQP
    own = [str(Path(p).resolve()) for p in (*designs, *main)]
    own_includes = tuple(f"-I{d}" for d in sorted({str(Path(p).parent) for p in own}))   # the designs' headers
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="law-sources-", dir=out.parent) as tmp:
        sources = Path(tmp)
        for dest, path in spec.files.items():
            (sources / dest).parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(path, sources / dest)
        groups = [*spec.groups, SourceGroup(tuple(own), (*LAW_FLAGS, *own_includes))]
        compile_binary(sources, groups, "linux", compiler, out, include_dirs=spec.include_dirs, export_all=True,
                       program=bool(main))
    return out


def native_paths(out_dir: Path = DEFAULT_OUT, name: str = "RCCIEngine") -> Dict[str, Path]:
    """FMI version -> where ``build --native`` writes the FMU."""
    out_dir = Path(out_dir)
    return {"2": out_dir / f"{name}.fmu", "3": out_dir / "fmi3" / f"{name}.fmu"}


def build_all(out_dir: Path = DEFAULT_OUT, names: Optional[Sequence[str]] = None, echo=print,
              settings: Optional[Mapping[str, object]] = None, model: Optional[Path] = None) -> List[Path]:
    """Build native FMUs, FMI 2.0 into ``out_dir`` and 3.0 into ``out_dir/fmi3``; each is validated (fmpy).

    ``names``: of SPECS (default: all; with ``settings`` or ``model``: the controllers PSSC, DSMC, PSSCplus).
    ``settings``: the controllers' parameters other than their defaults, keyed by the FMU's parameter name
    without a prefix (``{"FQ_min": 19, "lambda": 0.95, "process_std[2]": 0.3}``; ``--set controller.FQ_min=19``
    on the command line); those fixed at build (:func:`fixed_parameters`) become the constants' values, the
    others (``N_e``, ``delay_cycles``, ``preview``) the parameters' start values. ``model``: a linear-model
    JSON (``rcci-cosim linearize``, ARX included) the controllers are designed on instead of ours. Returns
    the written FMU paths; ValueError for a bad setting (``objective = "socp"`` included: Python only) or model.
    """
    from cosim.tools.build import fmpy_problems

    if names is None:
        names = ["PSSC", "DSMC", "PSSCplus"] if settings or model is not None else list(SPECS)
    unknown = [n for n in names if n not in SPECS]
    if unknown:
        raise ValueError(f"no native FMU {', '.join(unknown)}; native FMUs: {', '.join(SPECS)}")
    built = []
    for name in names:
        for version, path in native_paths(out_dir, name).items():
            fmu = build_native(name, version, path, echo=echo, settings=settings, model=model)
            problems = fmpy_problems(fmu)
            if problems:
                raise RuntimeError(f"{fmu} does not validate:\n  " + "\n  ".join(problems))
            built.append(fmu)
    return built


def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()
