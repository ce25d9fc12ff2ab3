"""Build our FMUs with pythonfmu; each bundles all of our code it needs.

An FMU's ``resources/`` holds its pythonfmu script, the packages it imports
(``fmu_common`` plus its own), and a ``requirements.txt`` of third-party
packages (``pythonfmu deploy -f X.fmu`` installs them into the host Python).
The modelDescription.xml is made complete by :class:`fmu_common.CycleSlave`
at build time; every build is checked with ``fmpy`` validation afterwards.
Our FMUs declare ``canGetAndSetFMUstate`` and ``canSerializeFMUstate``
(:data:`STATE_OPTIONS`): CycleSlave and its subclasses save and restore their
whole internal state (see "State contract" in :mod:`fmu_common.slave`).
"""
from __future__ import annotations

import functools
import importlib
import json
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, Iterable, List, Mapping, Optional, Sequence

from cosim.fmi.description import fmpy_problems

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


#: pythonfmu model options of our FMUs (all implement the state hooks of fmu_common.slave)
STATE_OPTIONS = {"canGetAndSetFMUstate": True, "canSerializeFMUstate": True}

CONTROLLER_REQUIREMENTS = ("numpy>=1.24", "scipy>=1.11", "qpsolvers>=4.3", "daqp>=0.5", "clarabel>=0.7")

SPECS = {
    spec.name: spec
    for spec in (
        FMUSpec("RCCIEngine", "fmu_plant", "rcci_engine_fmu.py", ("fmu_common", "fmu_plant"),
                ("numpy>=1.24",), "MODEL.md"),
        *(FMUSpec(name, "fmu_controller", script, ("fmu_common", "fmu_controller"), CONTROLLER_REQUIREMENTS)
          for name, script in (("PSSC", "pssc_fmu.py"), ("DSMC", "dsmc_fmu.py"), ("PSSCplus", "psscplus_fmu.py"))),
    )
}


#: our controller FMUs, selectable by name wherever a controller FMU is accepted: name -> FMU (SPECS)
#: ("PSSC+" is the PSSCplus FMU: the PSSC with the PSSC+ preset, fmu_controller/psscplus_fmu.py)
OUR_CONTROLLERS = {"PSSC": "PSSC", "DSMC": "DSMC", "PSSC+": "PSSCplus"}


def ensure_fmus(names, out_dir: Path = DEFAULT_OUT, echo=print) -> List[Path]:
    """Paths of our FMUs in ``out_dir`` (FMU names or OUR_CONTROLLERS names), building those that are missing."""
    out_dir = Path(out_dir)
    names = [OUR_CONTROLLERS.get(n, n) for n in names]
    missing = [n for n in names if not (out_dir / f"{n}.fmu").is_file()]
    if missing:
        echo(f"building {', '.join(missing)} into {out_dir} ...")
        build(missing, out_dir)
    return [out_dir / f"{n}.fmu" for n in names]


#: environment switch of our FMUs (engine and controllers): "native" (the C FMUs, default where a C compiler
#: is present) or "python" (the pythonfmu FMUs)
FMUS_ENV = "RCCI_FMUS"


def fmu_kind() -> str:
    """Which of our FMUs the tools use: ``RCCI_FMUS`` ("native" or "python"), by default native where a C
    compiler can build them, else python."""
    from cosim.tools.native_build import compilers

    kind = os.environ.get(FMUS_ENV, "").strip().lower()
    if kind not in ("", "native", "python"):
        raise ValueError(f"{FMUS_ENV}={kind!r}: must be 'native' or 'python'")
    if kind == "native" or (kind == "" and compilers()["linux"] is not None):
        return "native"
    return "python"


def _native_or_python(name: str, fmus: Path, build_native, echo, python=lambda path: path):
    """``build_native()``; if that build fails, ``python(path)`` of our pythonfmu FMU ``name`` (said through
    ``echo``), unless ``RCCI_FMUS=native`` asks for the native one (then the failure is raised)."""
    try:
        return build_native()
    except RuntimeError as exc:
        if os.environ.get(FMUS_ENV, "").strip().lower() == "native":
            raise
        echo(f"the native {name} could not be built ({exc}); using the pythonfmu one")
        return python(ensure_fmus([name], fmus, echo=echo)[0])


def plant_fmu(value: Optional[str] = None, fmus: Optional[Path] = None, echo=print) -> Path:
    """--plant: a path, or (None) our engine FMU in ``fmus`` (default models/fmu/), built if missing:
    the native one (``<fmus>/native/RCCIEngine.fmu``, FMI 2.0) or, with RCCI_FMUS=python, the
    pythonfmu one (``<fmus>/RCCIEngine.fmu``); see :func:`fmu_kind`."""
    if value:
        return Path(value)
    fmus = Path(fmus or DEFAULT_OUT)
    if fmu_kind() == "python":
        return ensure_fmus(["RCCIEngine"], fmus, echo=echo)[0]
    return _native_or_python("RCCIEngine", fmus, lambda: _native_fmu("RCCIEngine", fmus / "native", {}, echo), echo)


@dataclass(frozen=True)
class ControllerFMU:
    """The controller FMU of a run, and (our native controllers) the variant the run's settings asked for."""

    path: Path
    #: None, or (a native controller built with parameters other than its defaults) ``controller``, ``key``,
    #: ``parameters`` (those fixed at build, by FMU name), ``build_command``, ``built_now``
    variant: Optional[Dict[str, object]] = None


#: subfolder of ``<fmus>/native`` holding the native controller variants, one folder per variant key
VARIANTS = "variants"


def controller_for(value: Optional[str] = None, scenario=None, overrides: Optional[Mapping[str, Mapping]] = None,
                   fmus: Optional[Path] = None, echo=print) -> ControllerFMU:
    """The controller FMU of a run of ``scenario`` with ``overrides`` (``--set``; role -> name -> value).

    ``value``: a path (taken as it is), or the name of one of our controllers (PSSC, DSMC, PSSC+ or its FMU
    name PSSCplus; default PSSC), built into ``fmus`` (default models/fmu/) if missing. Which one
    :func:`fmu_kind` says: the pythonfmu FMU (its parameters are set at run time), or the native one, whose
    design parameters are fixed at build: then the scenario's ``[controller]`` and the overrides' controller
    values are looked at, and if one of those parameters differs from the native default the variant with
    them is used (:func:`native_controller`)."""
    if value is not None and value not in OUR_CONTROLLERS and value not in OUR_CONTROLLERS.values():
        if not Path(value).exists() and Path(value).suffix.lower() != ".fmu":  # a misspelt name, say "PSSc"
            raise OSError(f"{value}: no such file; a controller is an FMU path or one of ours: "
                          f"{', '.join(OUR_CONTROLLERS)}")
        return ControllerFMU(Path(value))
    name = OUR_CONTROLLERS.get(value or "PSSC", value or "PSSC")
    fmus = Path(fmus or DEFAULT_OUT)
    if fmu_kind() == "python":
        return ControllerFMU(ensure_fmus([name], fmus, echo=echo)[0])
    settings = {**(scenario.controller if scenario is not None else {}), **(overrides or {}).get("controller", {})}
    return _native_or_python(name, fmus, lambda: native_controller(name, settings, fmus, echo), echo,
                             python=ControllerFMU)


def native_controller(name: str, settings: Mapping[str, object], fmus: Path, echo=print) -> ControllerFMU:
    """Our native controller ``name`` (PSSC, DSMC, PSSCplus) for a run whose controller parameters are
    ``settings`` (FMU names; those not fixed at build are set at run time and ignored here).

    Without a fixed parameter other than the default: ``<fmus>/native/<name>.fmu``. Otherwise the variant
    with those parameters: ``<fmus>/native/variants/<key>/<name>.fmu`` (FMI 2.0; 3.0 in ``fmi3/``),
    where ``key`` (:func:`variant_key`) follows from the name, the parameters and the sources of the native
    build, so a variant is built once (said through ``echo``) and found again by later runs. Both are built if
    missing (RuntimeError if that fails); ValueError naming a parameter value the native law does not take."""
    from cosim.tools import native_build

    try:
        parameters = dict(variant_parameters(name, json.dumps(dict(settings), sort_keys=True, default=str)))
    except ValueError as exc:
        raise ValueError(f"native {name}: {exc} ({FMUS_ENV}=python runs the pythonfmu {name}, which takes "
                         "every setting at run time)") from None
    if not parameters:
        return ControllerFMU(_native_fmu(name, Path(fmus) / "native", {}, echo))
    key = variant_key(name, parameters)
    folder = Path(fmus) / "native" / VARIANTS / key
    built_now = not native_build.native_paths(folder, name)["2"].is_file()
    listed = ", ".join(f"{k} = {v}" for k, v in parameters.items())
    echo(f"{name}: variant {key} ({listed}) {'building into' if built_now else 'found in'} {folder}")
    path = _native_fmu(name, folder, parameters, echo)
    return ControllerFMU(path, {"controller": name, "key": key, "parameters": parameters,
                                "build_command": native_build.build_command(parameters), "built_now": built_now})


@functools.lru_cache(maxsize=256)
def variant_parameters(name: str, settings: str) -> Dict[str, object]:
    """The parameters of ``settings`` (a JSON object: FMU name -> value) fixed at build in the native
    controller ``name`` whose values (as the FMU types them) differ from its defaults, sorted by name."""
    from cosim.tools import native_build

    fixed = native_build.fixed_parameters(name)
    asked = {k: v for k, v in json.loads(settings).items() if k in fixed}
    if not asked:
        return {}
    defaults = native_build.controller_design(name)[2]
    wanted = native_build.controller_design(name, asked)[2]
    return {k: wanted[k] for k in sorted(asked) if wanted[k] != defaults[k]}


def variant_key(name: str, parameters: Mapping[str, object]) -> str:
    """16 hex digits of the SHA-256 of the controller's name, its parameters and :func:`native_sources_digest`."""
    import hashlib

    text = json.dumps({"controller": name, "parameters": dict(parameters), "sources": native_sources_digest()},
                      sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


@functools.lru_cache(maxsize=1)
def native_sources_digest() -> str:
    """SHA-256 over every file a native controller build reads: the packages fmu_common and fmu_controller
    (the design in Python, the law, the FMI layer, vendored DAQP) and cosim/tools/native_build.py."""
    import hashlib

    from cosim.tools import native_build

    files = [native_build.__file__]
    for package in ("fmu_common", "fmu_controller"):
        root = package_dir(package)
        files += [p for p in sorted(root.rglob("*")) if p.is_file() and "__pycache__" not in p.parts
                  and p.suffix != ".pyc"]
    digest = hashlib.sha256()
    for path in files:
        path = Path(path)
        digest.update(path.name.encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()


def _native_fmu(name: str, folder: Path, parameters: Mapping[str, object], echo) -> Path:
    """``<folder>/<name>.fmu`` (FMI 2.0), built there if missing with FMI 3.0 in ``fmi3/``: our engine or
    controller (with the win64 binary where the cross compiler is), or a variant (this platform's binary,
    staged in a sibling folder and moved into place, so that a concurrent build of the same variant leaves
    whole FMUs)."""
    from cosim.tools import native_build

    path = native_build.native_paths(folder, name)["2"]
    if path.is_file():
        return path
    if not parameters:
        echo(f"building the native {name} into {folder} ...")
        native_build.build_all(folder, [name], echo=echo)
        return path
    stage = Path(tempfile.mkdtemp(prefix=f".{folder.name}-", dir=_mkdir(folder.parent)))
    try:
        for version, staged in native_build.native_paths(stage, name).items():
            fmu = native_build.build_native(name, version, staged, targets=("linux",), echo=echo, settings=parameters)
            problems = fmpy_problems(fmu)
            if problems:
                raise RuntimeError(f"{fmu} does not validate:\n  " + "\n  ".join(problems))
        try:
            stage.rename(folder)
        except OSError:  # built meanwhile by another process
            pass
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    return path


def _mkdir(folder: Path) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def package_dir(package: str) -> Path:
    return Path(importlib.import_module(package).__file__).parent


def build_fmu(spec: FMUSpec, out_dir: Path = DEFAULT_OUT, start_values: Optional[Mapping[str, object]] = None,
              model: Optional[Mapping[str, object]] = None) -> Path:
    """Build one FMU into ``out_dir``; raise RuntimeError if it does not validate.

    ``start_values`` (variable name -> value) builds a *variant*: the FMU's
    parameters start at these values instead of the code's defaults (see
    :func:`build_variant`). ``model`` (a controller's design model, JSON
    dict) is bundled instead of ``models/rcci_linear.json`` (see
    :func:`build_for_model`).
    """
    from pythonfmu.builder import FmuBuilder

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=f"rcci_build_{spec.name}_") as tmp:
        stage = Path(tmp)
        project_files: List[Path] = []
        for package in spec.bundled:
            target = stage / "bundle" / package
            shutil.copytree(package_dir(package), target,
                            ignore=shutil.ignore_patterns("__pycache__", "*.pyc", spec.script, "native"))
            if model is not None and package == "fmu_controller":
                from fmu_controller.fmu_adapter import MODEL_IN_RESOURCES

                (stage / "bundle" / MODEL_IN_RESOURCES).write_text(json.dumps(model, indent=2) + "\n")
            project_files.append(target)
        requirements = stage / "bundle" / "requirements.txt"
        requirements.write_text("".join(f"{r}\n" for r in spec.requirements))
        project_files.append(requirements)
        script = stage / spec.script
        shutil.copy2(package_dir(spec.package) / spec.script, script)
        if start_values:
            _append_start_values(script, start_values)
        documentation = None
        if spec.documentation:
            documentation = stage / "documentation"
            documentation.mkdir()
            shutil.copy2(package_dir(spec.package) / spec.documentation, documentation)
        fmu = FmuBuilder.build_FMU(script, dest=out_dir / f"{spec.name}.fmu",
                                   project_files=project_files, documentation_folder=documentation,
                                   **STATE_OPTIONS)
    reproducible_fmu(fmu)
    problems = fmpy_problems(fmu)
    if start_values:
        problems += _start_value_problems(fmu, start_values)
    if problems:
        raise RuntimeError(f"{fmu} does not validate:\n  " + "\n  ".join(problems))
    return Path(fmu)


#: the time stamp of every zip entry of a reproducible FMU (the earliest a zip can hold)
ZIP_EPOCH = (1980, 1, 1, 0, 0, 0)


def write_reproducible_zip(path, entries: Mapping[str, bytes]) -> Path:
    """Write ``entries`` (archive name -> bytes) as a zip whose bytes follow from them alone: sorted by name,
    every entry stamped :data:`ZIP_EPOCH` with mode 0644, deflated at level 9."""
    import zipfile

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED, compresslevel=9) as z:
        for name in sorted(entries):
            info = zipfile.ZipInfo(name, ZIP_EPOCH)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.create_system = 3  # unix: the mode below is read as such
            info.external_attr = 0o644 << 16
            z.writestr(info, entries[name], compresslevel=9)
    return path


def reproducible_fmu(path) -> Path:
    """Rewrite an FMU so that the same content gives the same file (and SHA-256, hence the same campaign
    job ids): its GUID becomes a UUID of the content's SHA-256 (the GUID and the build time left out), the
    build time (``generationDateAndTime``, optional) is dropped, and the zip is
    :func:`write_reproducible_zip`'s."""
    import hashlib
    import re
    import uuid
    import zipfile

    with zipfile.ZipFile(path) as z:
        entries = {i.filename: z.read(i) for i in z.infolist() if not i.is_dir()}
    xml = entries["modelDescription.xml"].decode("utf-8")
    xml = re.sub(r'\s+generationDateAndTime="[^"]*"', "", xml, count=1)
    blank = re.sub(r'(\sguid=")[^"]*(")', r"\1\2", xml, count=1)
    digest = hashlib.sha256()
    for name in sorted(entries):
        digest.update(name.encode() + b"\0")
        digest.update(blank.encode("utf-8") if name == "modelDescription.xml" else entries[name])
    guid = str(uuid.UUID(bytes=digest.digest()[:16], version=5))
    entries["modelDescription.xml"] = re.sub(r'(\sguid=")[^"]*(")', lambda m: m.group(1) + guid + m.group(2),
                                             xml, count=1).encode("utf-8")
    return write_reproducible_zip(path, entries)


def build(names: Optional[Iterable[str]] = None, out_dir: Path = DEFAULT_OUT) -> List[Path]:
    """Build the named FMUs (default: all) into ``out_dir``."""
    names = list(names) if names else list(SPECS)
    unknown = [n for n in names if n not in SPECS]
    if unknown:
        raise ValueError(f"unknown FMU {', '.join(unknown)}; known: {', '.join(SPECS)}")
    return [build_fmu(SPECS[n], out_dir) for n in names]


def build_for_model(model_path, out_dir: Optional[Path] = None,
                    names: Sequence[str] = tuple(OUR_CONTROLLERS.values())) -> List[Path]:
    """``rcci-cosim build --model MODEL.json``: our controller FMUs (PSSC, DSMC, PSSCplus) designed on that model.

    The model is checked first (it loads, and a PSSC and a DSMC with its
    bounds can be built on it: relative degree one, a terminal set), then
    bundled with its source recorded (``design_source``: file name and
    SHA-256); the FMUs' operating point, output start values and terminal
    set follow it, their bound parameters start at the model's design box
    (:meth:`fmu_controller.linear_model.LinearModel.design_bounds`, read by
    the adapter from the bundled model), and their description names the
    model and its engine. Default folder: ``models/fmu/<model stem>/``.
    ValueError for an unusable model.
    """
    import dataclasses

    import numpy as np

    from cosim.fmi.fmu_io import sha256
    from fmu_controller.controller import ControllerSettings, CycleController
    from fmu_controller.linear_model import LinearModel, read_model_file

    model_path = Path(model_path)
    data = read_model_file(model_path)
    lm = LinearModel.from_dict(data)
    start = lm.design_bounds()
    settings = dataclasses.replace(ControllerSettings(), **start)
    for law in ("pssc", "dsmc"):
        try:
            CycleController(lm, settings, law=law)
        except (ValueError, np.linalg.LinAlgError) as exc:
            raise ValueError(f"{model_path}: no {law.upper()} can be designed on this model: {exc}") from None
    data = dict(data, design_source={"file": model_path.name, "sha256": sha256(model_path)})
    out_dir = Path(out_dir) if out_dir is not None else DEFAULT_OUT / model_path.stem
    paths = [build_fmu(SPECS[OUR_CONTROLLERS.get(n, n)], out_dir, model=data) for n in names]
    problems = [p for path in paths for p in _start_value_problems(path, start)] if start else []
    if problems:
        raise RuntimeError("the built FMUs do not start at the model's design bounds:\n  " + "\n  ".join(problems))
    return paths


# -- variant builds (other parameter defaults) ------------------------------------
_VARIANT_MARK = "# -- rcci-cosim variant build (cosim/tools/build.py build_variant)"


def build_variant(name: str, out_dir, start_values: Mapping[str, object]) -> Path:
    """Build our FMU ``name`` into ``out_dir`` with other parameter start values.

    Same model name, identifier and modules as the regular build (a real
    "second version of the same FMU", e.g. a retuned controller), but its
    parameters ``start_values`` (name -> bool/int/float/str) start elsewhere:
    the staged copy of the pythonfmu script gets a few lines appended that set
    them after the slave's ``__init__`` (so the modelDescription's start values
    and the run-time defaults agree). A master that sets the parameter still
    wins. Unknown names, non-parameters or values the FMU did not take raise
    RuntimeError after the build. Nothing in our FMU sources changes.
    """
    if name not in SPECS:
        raise ValueError(f"unknown FMU {name}; known: {', '.join(SPECS)}")
    if not start_values:
        raise ValueError("build_variant: no start values given")
    return build_fmu(SPECS[name], Path(out_dir), start_values=start_values)


def _append_start_values(script: Path, start_values: Mapping[str, object]) -> None:
    import json

    values = json.loads(json.dumps(dict(start_values)))  # JSON types only, as written into the script
    for k, v in values.items():
        if not isinstance(v, (bool, int, float, str)):
            raise ValueError(f"start value {k} = {v!r}: must be a bool, int, float or str")
    block = f"""

{_VARIANT_MARK}: parameter start values other than the code's defaults.
def _rcci_variant(_globals, _values):
    import pythonfmu as _pf

    def _patch(cls):
        init = cls.__init__

        def __init__(self, **kwargs):
            init(self, **kwargs)
            for _name, _value in _values.items():
                try:  # nothing may raise into pythonfmu's C++ (checked after the build)
                    setattr(self, _name, _value)
                except Exception:
                    pass

        cls.__init__ = __init__

    for _obj in list(_globals.values()):
        if (isinstance(_obj, type) and issubclass(_obj, _pf.Fmi2Slave) and _obj.__module__ == _globals["__name__"]):
            _patch(_obj)


_rcci_variant(globals(), {values!r})
"""
    with open(script, "a", encoding="utf-8") as f:
        f.write(block)


def _start_value_problems(fmu, start_values: Mapping[str, object]) -> List[str]:
    """Variant check: every overridden name is a parameter of the FMU and starts at the value given."""
    from fmpy import read_model_description

    variables = {v.name: v for v in read_model_description(str(fmu), validate=False).modelVariables}
    problems = []
    for name, value in start_values.items():
        v = variables.get(name)
        if v is None or v.causality not in ("parameter", "input"):
            problems.append(f"variant start value {name}: not a parameter or input of the FMU")
            continue
        start = v.start
        if v.type == "Real":
            ok = start is not None and float(start) == float(value)
        elif v.type == "Boolean":
            ok = str(start).lower() in ("true", "1") if value else str(start).lower() in ("false", "0")
        else:
            ok = str(start) == str(value)
        if not ok:
            problems.append(f"variant start value {name} = {value!r}: the built FMU starts at {start!r}")
    return problems
