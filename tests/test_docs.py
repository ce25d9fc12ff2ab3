"""The documentation: the site builds strictly, the generated reference covers the code, the README
keeps CI's two commands, and every walk-through page runs.

A page with ``walkthrough: true`` in its front matter is a walk-through: its ```sh blocks run in
order, in one bash script, in a fresh folder laid out like a checkout after the README's first command (the
repository's files linked, our FMUs built once per session, the win64 cross compiler hidden), so a page
cannot lose a step or a file it uses.
``needs: [cc]`` in the front matter skips the page without a C compiler.
"""
from __future__ import annotations

import importlib.util
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from cfmu import compiler

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
HAS_MKDOCS = importlib.util.find_spec("mkdocs") is not None and importlib.util.find_spec("material") is not None
needs_mkdocs = pytest.mark.skipif(not HAS_MKDOCS, reason="mkdocs/mkdocs-material not installed: pip install '.[docs]'")
OUR_FMUS = ("RCCIEngine", "PSSC", "DSMC", "PSSCplus")
#: entries of the checkout a walk-through folder does not link (it gets its own models/fmu and results)
NOT_LINKED = {"models", "results", "site", "mutants", ".git", ".venv"}
REQUIREMENTS = {"cc": lambda: compiler() is not None}
#: the prefix of the win64 cross compiler's programs (cosim.tools.native_build.MINGW is its gcc)
CROSS_COMPILER = "x86_64-w64-mingw32-"


def front_matter(text: str) -> dict:
    """The page's YAML front matter, the flat ``key: value`` and ``key: [a, b]`` lines our pages use."""
    if not text.startswith("---\n"):
        return {}
    meta = {}
    for line in text[4:text.index("\n---\n", 4)].splitlines():
        key, _, value = line.partition(":")
        value = value.strip()
        meta[key.strip()] = [v.strip() for v in value[1:-1].split(",") if v.strip()] if value.startswith("[") \
            else value
    return meta


def sh_blocks(text: str) -> list:
    """The ```sh blocks of a Markdown page, in order."""
    return re.findall(r"^```sh\n(.*?)^```$", text, flags=re.M | re.S)


def walkthrough_pages() -> list:
    return sorted(p for p in DOCS.rglob("*.md") if front_matter(p.read_text(encoding="utf-8")).get("walkthrough")
                  == "true")


def _docs_module(name: str):
    """The module docs/<name>.py (the site's hook or griffe extension), loaded from its file."""
    spec = importlib.util.spec_from_file_location(f"docs_{name}", DOCS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _hooks():
    return _docs_module("hooks")


@needs_mkdocs
def test_the_site_builds_strictly_with_the_generated_reference(tmp_path):
    site = tmp_path / "site"
    done = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(site)],
                          cwd=ROOT, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "NO_MKDOCS_2_WARNING": "1"})
    assert done.returncode == 0, done.stderr[-4000:]
    fmus = (site / "reference" / "fmus" / "index.html").read_text(encoding="utf-8")
    assert "CA50_ref_preview[10]" in fmus and "noise_IMEP" in fmus and "start (PSSCplus)" in fmus
    assert "FALLBACK_DSMC" in (site / "reference" / "status" / "index.html").read_text(encoding="utf-8")
    assert "class=\"doc doc-object doc-class\"" in \
        (site / "reference" / "api" / "controller" / "index.html").read_text(encoding="utf-8")
    assert "Geometry and grid" in (site / "design" / "plant-model" / "index.html").read_text(encoding="utf-8")
    for page in (site / "reference" / "api").rglob("index.html"):   # docstrings' reST markup rendered
        html = page.read_text(encoding="utf-8")
        assert not re.search(r"``|:(func|class|data|mod|meth|attr):`|^=====", html, flags=re.M), page
    loop = (site / "reference" / "api" / "loop" / "index.html").read_text(encoding="utf-8")
    assert 'href="#cosim.loop.contract.guess_contract"><code>guess_contract</code></a>' in loop


@needs_mkdocs
def test_docstring_rest_markup_becomes_markdown_code_references_tables_and_titles():
    import griffe

    module = griffe.Module("pkg")
    module.set_member("helper", griffe.Function("helper"))
    module.set_member("other", griffe.Alias("other", "elsewhere.other"))
    text = ("Uses ``x = 1`` and :func:`helper`, :func:`~pkg.helper`, :class:`other`, :data:`a.b <pkg.B>`.\n"
            "Timing\n------\nIn one call::\n\n    y = f(x)\n\nParameters\n----------\n"
            "====  =======\nbit   name\n====  =======\n0     OK\n1     MEAS\n      rejected\n====  =======\n")
    out = _docs_module("griffe_rest").to_markdown(text, module)
    assert "`x = 1`" in out and "``" not in out
    assert '<autoref identifier="pkg.helper" optional>`helper`</autoref>' in out
    assert out.count('identifier="pkg.helper"') == 2 and '<autoref identifier="elsewhere.other" optional>' in out
    assert '<autoref identifier="pkg.B" optional>`a.b`</autoref>' in out
    assert "**Timing**\n" in out and "In one call:\n" in out and "    y = f(x)" in out
    assert "Parameters\n----------" in out                                       # numpy's own section
    assert "| bit | name |\n|---|---|\n| 0 | OK |\n| 1 | MEAS rejected |" in out


@needs_mkdocs
def test_the_cli_reference_lists_every_command_and_option_of_the_parser():
    from cosim.cli.main import options, subcommands

    page = _hooks().cli_page()
    sections = dict(re.findall(r"^## (\S+)\n(.*?)(?=^## |\Z)", page, flags=re.M | re.S))
    missing = []
    for name, (_, sp) in subcommands().items():
        if name not in sections:
            missing.append(name)
            continue
        missing += [f"{name} {o}" for action in options(sp) for o in action.option_strings
                    if o.startswith("--") and o not in sections[name]]
    assert not missing, f"the CLI reference lacks: {', '.join(missing)}"


@needs_mkdocs
def test_the_status_reference_names_every_status_bit_with_its_meaning():
    from fmu_controller.controller import Status

    page = _hooks().status_page()
    for bit in Status.__members__.values():
        assert re.search(rf"^\| {int(bit)} \| `{bit.name}` \| \S", page, flags=re.M), bit.name


@needs_mkdocs
def test_the_status_output_of_every_controller_fmu_names_every_status_bit():
    from fmu_controller.controller import Status

    hooks = _hooks()
    for name in ("PSSC", "DSMC", "PSSCplus"):
        status = next(sv for sv in hooks.model_description(name).find("ModelVariables") if sv.get("name") == "status")
        for bit in Status.__members__.values():
            if bit:
                assert f"{int(bit)} {bit.name}" in status.get("description"), (name, bit.name)


@needs_mkdocs
def test_the_status_table_parser_refuses_a_docstring_without_the_table():
    with pytest.raises(ValueError, match="no status table"):
        _hooks().status_meanings("Status\n------\nno table here\n")


@needs_mkdocs
def test_the_exit_code_table_is_generated_and_lists_every_exit_code():
    from cosim.runtime import exits

    codes = {v for k, v in vars(exits).items() if k.startswith("EXIT_") and isinstance(v, int)}
    codes |= set(exits.EXIT_CODES.values())
    text = (DOCS / "guide" / "commands.md").read_text(encoding="utf-8")
    assert "<!-- generated: exit-codes -->" in text and "| 130 |" not in text     # not written by hand
    page = _hooks().fill_tables(text)
    listed = {int(c) for c in re.findall(r"^\| (\d+) \| \S", page, flags=re.M)}
    assert listed == codes, (listed, codes)


@needs_mkdocs
def test_the_regress_tolerance_table_is_generated_with_every_default_band():
    from cosim.tools.regress import DEFAULT_TOLERANCES

    text = (DOCS / "guide" / "regress.md").read_text(encoding="utf-8")
    assert "<!-- generated: regress-tolerances -->" in text and "| any other column |" not in text
    page = _hooks().fill_tables(text)
    rows = {signal: (a, r) for names, a, r in re.findall(r"^\| (`.*?) \| (\S+) \| (\S+) \|$", page, flags=re.M)
            for signal in re.findall(r"`(\w+)`", names)}
    assert set(rows) == set(DEFAULT_TOLERANCES), set(rows) ^ set(DEFAULT_TOLERANCES)
    for signal, (a, r) in DEFAULT_TOLERANCES.items():
        assert rows[signal] == (("exact", "exact") if a == r == 0 else (f"{a:g}", f"{r:g}")), signal


@needs_mkdocs
def test_a_generated_table_mark_of_an_unknown_table_fails_the_build():
    with pytest.raises(ValueError, match="no such table"):
        _hooks().fill_tables("text\n<!-- generated: no-such-table -->\n", "page.md")


def test_the_readme_is_short_and_starts_with_the_two_ci_commands():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    assert len(text.splitlines()) <= 200
    blocks = sh_blocks(text)[:2]
    assert len(blocks) == 2 and all(len(b.strip().splitlines()) == 1 for b in blocks), blocks
    assert "pip install ." in blocks[0] and "'.[test,docs]'" in blocks[1] and "pytest" in blocks[1], blocks


def test_walk_through_pages_exist_and_have_commands():
    pages = {p.relative_to(DOCS).as_posix() for p in walkthrough_pages()}
    assert {"guide/run.md", "guide/own-engine.md", "guide/regress.md", "campaigns.md"} <= pages, pages
    for page in walkthrough_pages():
        assert sh_blocks(page.read_text(encoding="utf-8")), f"{page}: a walk-through without sh blocks"


@pytest.fixture
def checkout(request, tmp_path, built, fmu_dir):
    """A folder laid out like a checkout after the README's first command: the repository's files linked,
    models/ without the build output, models/fmu/ holding our FMUs of this test session (the Python ones linked;
    with a C compiler the native ones in native/, copied: a page's build may write over them)."""
    for entry in ROOT.iterdir():
        if entry.name not in NOT_LINKED:
            (tmp_path / entry.name).symlink_to(entry)
    (tmp_path / "models").mkdir()
    for entry in (ROOT / "models").iterdir():
        if entry.name != "fmu":
            (tmp_path / "models" / entry.name).symlink_to(entry)
    (tmp_path / "models" / "fmu").mkdir()
    for name in OUR_FMUS:
        (tmp_path / "models" / "fmu" / f"{name}.fmu").symlink_to(built(name))
    native = request.getfixturevalue("native_build").fmus.values() if compiler() is not None else ()
    for path in native:
        copy = tmp_path / "models" / "fmu" / path.relative_to(fmu_dir)
        copy.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(path, copy)
    return tmp_path


@pytest.fixture(scope="session")
def path_without_cross_compiler(tmp_path_factory) -> str:
    """PATH with this Python's folder first and the win64 cross compiler hidden (a folder holding it stands in
    as a folder of links to its other programs): a walk-through's ``build --native`` builds this platform's
    binaries, as on a machine without mingw. The win64 builds and their run under wine are tests of their own
    (tests/test_native_engine.py, tests/test_native_controller.py)."""
    folders = []
    for folder in [str(Path(sys.executable).parent), *os.environ.get("PATH", "").split(os.pathsep)]:
        if folder and any(Path(folder).glob(CROSS_COMPILER + "*")):
            shadow = tmp_path_factory.mktemp("bin")
            for program in Path(folder).iterdir():
                if not program.name.startswith(CROSS_COMPILER):
                    (shadow / program.name).symlink_to(program)
            folder = str(shadow)
        folders.append(folder)
    return os.pathsep.join(folders)


@pytest.mark.parametrize("page", walkthrough_pages(), ids=lambda p: p.relative_to(DOCS).as_posix())
def test_walk_through_runs_from_its_page(page, checkout, path_without_cross_compiler):
    text = page.read_text(encoding="utf-8")
    for need in front_matter(text).get("needs", []):
        if not REQUIREMENTS[need]():
            pytest.skip(f"{page.name} needs {need}")
    script = "\n".join(f"echo '>>> {page.name}, block {i + 1}' >&2\n{block}"
                       for i, block in enumerate(sh_blocks(text)))
    env = {**os.environ, "PATH": path_without_cross_compiler,
           "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")])),
           "MPLBACKEND": "Agg"}
    done = subprocess.run(["bash", "-euo", "pipefail", "-c", script], cwd=checkout, env=env,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, f"{page.name} stops:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
