"""The plant FMU in a non-Python host: a small C program, compiled here with the
system C compiler against the FMI 2.0 headers that ship with fmpy, dlopens the FMU's binary, steps 10
cycles and prints CA50 and IMEP; the values must equal what fmpy reads for the same cycles.

Run with the setup of docs/other-tools.md ("Non-Python hosts on Linux"): LD_PRELOAD = this
interpreter's shared libpython, PYTHONHOME = its base prefix, PYTHONPATH = its site-packages (numpy).

Without a C compiler or a shared libpython the tests skip, naming what is missing. Where the C host
is expected to run (e.g. CI), set RCCI_REQUIRE_C_HOST=1: a missing precondition then fails instead.
"""
from __future__ import annotations

import os
import re
import shutil
import site
import subprocess
import sys
import sysconfig
from pathlib import Path

import numpy
import pytest
from fmpy import extract, read_model_description

from cosim.fmi.fmu_io import FMUInstance

HOST_SOURCE = Path(__file__).parent / "c_host" / "fmu_host.c"
PERIOD = 0.12
#: (SOI, FQ) per cycle: a walk around the operating point
INPUTS = [(40.0 + 1.5 * k, 19.0 + 0.25 * (k % 4)) for k in range(10)]
#: Real parameters: cyclic variability on, so the embedded interpreter's random generator runs too
PARAMETERS = {"cv_CA50": 1.0, "cv_IMEP": 10.0}

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"),
                                reason="the C host uses dlopen and LD_PRELOAD: Linux only")

#: "1" where the C-host test must run: a missing precondition fails instead of skipping
REQUIRE_ENV = "RCCI_REQUIRE_C_HOST"
NO_SHARED_LIBPYTHON = ("this Python has no shared libpython (Py_ENABLE_SHARED=0 and none mapped): a non-Python "
                       "host cannot load pythonfmu FMUs with it; use a --enable-shared build (see docs/other-tools.md)")


def unavailable(reason: str):
    """Skip for ``reason``, or fail with it where the C host is required (RCCI_REQUIRE_C_HOST=1)."""
    if os.environ.get(REQUIRE_ENV) == "1":
        pytest.fail(f"{REQUIRE_ENV}=1 but {reason}", pytrace=False)
    pytest.skip(reason)


def shared_libpython() -> Path | None:
    """This interpreter's shared libpython: sysconfig's LIBDIR/INSTSONAME or LDLIBRARY, else the
    libpython mapped into this process (e.g. a distribution Python whose LIBDIR differs)."""
    libdir = sysconfig.get_config_var("LIBDIR") or ""
    for name in (sysconfig.get_config_var("INSTSONAME"), sysconfig.get_config_var("LDLIBRARY")):
        if name and ".so" in name and (Path(libdir) / name).is_file():  # LDLIBRARY is libpython3.x.a if static
            return (Path(libdir) / name).resolve()
    try:
        maps = Path("/proc/self/maps").read_text()
    except OSError:
        return None
    found = re.search(r"(/\S*libpython3\.\d+\S*\.so\S*)", maps)
    return Path(found.group(1)).resolve() if found else None


def host_environment(libpython: Path) -> dict:
    """The documented setup for a non-Python host, derived from the running interpreter."""
    paths = []
    for p in [*site.getsitepackages(), sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]]:
        if p not in paths and Path(p).is_dir():
            paths.append(p)
    env = dict(os.environ)
    env.update({
        "LD_PRELOAD": str(libpython),
        "PYTHONHOME": sys.base_prefix,
        "PYTHONPATH": os.pathsep.join(paths),
        "PYTHONNOUSERSITE": "1",
        "PYTHONVERBOSE": "1",  # lets the test see where the embedded interpreter imports numpy from
    })
    return env


@pytest.fixture(scope="module")
def host(tmp_path_factory):
    compiler = shutil.which("cc")
    if compiler is None:
        unavailable("no system C compiler: `cc` is not on PATH")
    import fmpy

    headers = Path(fmpy.__file__).parent / "c-code"
    assert (headers / "fmi2Functions.h").is_file(), f"fmpy ships no FMI 2.0 headers in {headers}"
    exe = tmp_path_factory.mktemp("c_host") / "fmu_host"
    done = subprocess.run([compiler, "-std=c99", "-D_POSIX_C_SOURCE=200809L", "-Wall", "-Wextra", "-O1",
                           f"-I{headers}", "-o", str(exe), str(HOST_SOURCE), "-ldl"],
                          capture_output=True, text=True)
    assert done.returncode == 0, f"compiling {HOST_SOURCE.name} failed:\n{done.stderr}"
    return exe


def require_shared_libpython() -> Path:
    """This interpreter's shared libpython, else :func:`unavailable` (skip, or fail if required)."""
    libpython = shared_libpython()
    if libpython is None:
        unavailable(NO_SHARED_LIBPYTHON)
    return libpython


def test_libpython_is_shared():
    """The precondition of LD_PRELOAD, stated separately: with a static interpreter this test skips,
    naming the cause, and fails with that message where RCCI_REQUIRE_C_HOST=1."""
    print(f"\nPy_ENABLE_SHARED={sysconfig.get_config_var('Py_ENABLE_SHARED')} "
          f"LDLIBRARY={sysconfig.get_config_var('LDLIBRARY')} LIBDIR={sysconfig.get_config_var('LIBDIR')} "
          f"-> {shared_libpython()}")
    assert require_shared_libpython().is_file()


@pytest.mark.parametrize("required, outcome", [(None, pytest.skip.Exception), ("1", pytest.fail.Exception)])
def test_a_static_interpreter_skips_or_fails_as_stated(monkeypatch, required, outcome):
    monkeypatch.setattr(sys.modules[__name__], "shared_libpython", lambda: None)
    if required is None:
        monkeypatch.delenv(REQUIRE_ENV, raising=False)
    else:
        monkeypatch.setenv(REQUIRE_ENV, required)
    with pytest.raises(outcome) as info:
        require_shared_libpython()
    assert "no shared libpython" in str(info.value)
    assert (REQUIRE_ENV in str(info.value)) == (required == "1")


def test_c_host_reads_the_values_fmpy_reads(host, plant_fmu, tmp_path):
    libpython = require_shared_libpython()
    md = read_model_description(str(plant_fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    unzipped = tmp_path / "RCCIEngine"
    extract(str(plant_fmu), str(unzipped))
    binary = unzipped / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.so"
    resources = (unzipped / "resources").as_uri()

    args = [str(host), str(binary), resources, md.guid, *(str(vr[n]) for n in ("SOI", "FQ", "CA50", "IMEP")),
            repr(PERIOD), *(f"{vr[name]}={value!r}" for name, value in PARAMETERS.items())]
    stdin = "".join(f"{soi!r} {fq!r}\n" for soi, fq in INPUTS)
    done = subprocess.run(args, input=stdin, capture_output=True, text=True, env=host_environment(libpython),
                          timeout=180)
    tail = "\n".join(line for line in done.stderr.splitlines() if not line.startswith(("#", "import ")))[-3000:]
    assert done.returncode == 0, f"C host exited with {done.returncode}:\n{tail}"
    rows = [line.split() for line in done.stdout.splitlines()]
    assert [int(r[0]) for r in rows] == list(range(1, len(INPUTS) + 1)), done.stdout
    c_values = [(float(r[1]), float(r[2])) for r in rows]
    # the embedded interpreter used this interpreter's numpy (PYTHONPATH), not another one
    assert str(Path(numpy.__file__).parent) in done.stderr

    with FMUInstance(plant_fmu, "fmpy") as fmu:
        fmu.initialize(0.0, PARAMETERS)
        fmpy_values = []
        for k, (soi, fq) in enumerate(INPUTS):
            fmu.set({"SOI": soi, "FQ": fq})
            fmu.do_step(k * PERIOD, PERIOD)
            y = fmu.get(["CA50", "IMEP"])
            fmpy_values.append((y["CA50"], y["IMEP"]))
    print("\ncycle  CA50 (C host)         CA50 (fmpy)           IMEP (C host)         IMEP (fmpy)")
    for k, (c, f) in enumerate(zip(c_values, fmpy_values), start=1):
        print(f"{k:5d}  {c[0]!r:21} {f[0]!r:21} {c[1]!r:21} {f[1]!r:21}")
    assert c_values == fmpy_values  # exact: same code, same numpy, same inputs and seed
    assert len({round(c[0], 6) for c in c_values}) > 5  # the inputs (and the variability) move the outputs
