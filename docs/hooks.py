"""MkDocs hook: the pages generated from the code at every build, so that they cannot go stale.

* ``reference/fmus.md``: every variable of our FMUs, from the modelDescription.xml that
  ``rcci-cosim build`` writes (the FMU classes' ``to_xml``, the same call pythonfmu's builder makes);
* ``reference/status.md``: the controller's status bits, from ``fmu_controller.controller.Status``;
* ``reference/cli.md``: every command and option, from the argument parser ``cosim.cli.main.parser()``;
* ``design/plant-model.md``: ``fmu_plant/MODEL.md`` (the file the build also copies into the engine
  FMU's ``documentation/``);
* ``changelog.md``: ``CHANGELOG.md``;

and the tables a hand-written page marks with ``<!-- generated: NAME -->`` (:data:`TABLES`): the exit codes
from ``cosim.runtime.exits.EXIT_MEANINGS``, the regression tolerance bands from
``cosim.tools.regress.DEFAULT_TOLERANCES``.

A generator that fails (a renamed module, a Status bit without a meaning) fails the build.
"""
from __future__ import annotations

import os
import re
import sys
from pathlib import Path

from mkdocs.structure.files import File

ROOT = Path(__file__).resolve().parent.parent

#: FMU name -> (module, class) of its pythonfmu script
FMUS = {
    "RCCIEngine": ("fmu_plant.rcci_engine_fmu", "RCCIEngine"),
    "PSSC": ("fmu_controller.pssc_fmu", "PSSC"),
    "DSMC": ("fmu_controller.dsmc_fmu", "DSMC"),
    "PSSCplus": ("fmu_controller.psscplus_fmu", "PSSCplus"),
}
HELP_WIDTH = "100"  # columns of the generated --help texts


def _cell(text) -> str:
    return "" if text is None else str(text).replace("|", "\\|").replace("\n", " ")


def model_description(name: str):
    """The modelDescription.xml root of our FMU ``name``, as the build writes it."""
    import importlib

    from cosim.tools.build import STATE_OPTIONS

    module, cls = FMUS[name]
    # resources = the repository root: the controllers read fmu_controller/data/rcci_linear.json from there
    slave = getattr(importlib.import_module(module), cls)(instance_name="docs", resources=str(ROOT))
    return slave.to_xml(STATE_OPTIONS)


def _variables(root) -> list:
    rows = []
    for sv in root.find("ModelVariables"):
        typed = sv[0]
        rows.append({"name": sv.get("name"), "causality": sv.get("causality", "local"),
                     "variability": sv.get("variability", "continuous"), "type": typed.tag,
                     "start": typed.get("start"), "unit": typed.get("unit"), "description": sv.get("description")})
    return rows


def _variable_table(rows, starts: dict) -> list:
    """Markdown table of ``rows`` with one start-value column per FMU of ``starts`` (FMU -> {name: start})."""
    head = ["name", "causality", "type", "unit", *(f"start ({fmu})" for fmu in starts), "description"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in rows:
        cells = [f"`{row['name']}`", row["causality"], row["type"], _cell(row["unit"]),
                 *(_cell(s.get(row["name"])) for s in starts.values()), _cell(row["description"])]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def fmus_page() -> str:
    roots = {name: model_description(name) for name in FMUS}
    rows = {name: _variables(root) for name, root in roots.items()}
    out = ["# FMU variables", "",
           "Every variable of our FMUs, read at each build of this site from the modelDescription.xml that "
           "`rcci-cosim build` writes. Units are those of the FMUs' `UnitDefinitions`; the behaviour "
           "around them is in [Our FMUs](../guide/fmus.md).", ""]
    for name in ("RCCIEngine",):
        out += [f"## {name}", "", f"*{_cell(roots[name].get('description'))}*", "",
                *_variable_table(rows[name], {name: {r["name"]: r["start"] for r in rows[name]}}), ""]
    controllers = [n for n in FMUS if n != "RCCIEngine"]
    layouts = {tuple((r["name"], r["causality"], r["type"], r["unit"]) for r in rows[n]) for n in controllers}
    out += ["## The controllers PSSC, DSMC and PSSCplus", ""]
    out += [f"- `{n}`: *{_cell(roots[n].get('description'))}*" for n in controllers] + [""]
    if len(layouts) == 1:
        out += ["The three share one interface; their start values differ where the table says so.", "",
                *_variable_table(rows[controllers[0]],
                                 {n: {r["name"]: r["start"] for r in rows[n]} for n in controllers}), ""]
    else:
        for n in controllers:
            out += [f"### {n}", "", *_variable_table(rows[n], {n: {r["name"]: r["start"] for r in rows[n]}}), ""]
    return "\n".join(out)


def status_meanings(doc: str) -> dict:
    """Bit name -> meaning, from the status table (reStructuredText simple table) of ``doc``."""
    lines = doc.splitlines()
    rules = [i for i, line in enumerate(lines) if re.fullmatch(r"=+(\s+=+)+", line.strip())]
    if len(rules) < 3:
        raise ValueError("fmu_controller.controller: no status table (three '====' rules) in its docstring")
    meanings, name = {}, None
    for line in lines[rules[1] + 1:rules[2]]:
        match = re.match(r"(\d+)\s+(\w+)\s+(.*)", line.strip())
        if match:
            name = match.group(2)
            meanings[name] = match.group(3)
        elif name and line.strip():
            meanings[name] += " " + line.strip()
    return meanings


def status_page() -> str:
    from fmu_controller import controller

    meanings = status_meanings(controller.__doc__)
    out = ["# Controller status bits", "",
           "The output `status` of our controller FMUs is a bit set; 0 is the normal case. Read from "
           "`fmu_controller.controller.Status` at each build of this site.", "",
           "| bit | name | meaning |", "|---|---|---|"]
    members = list(controller.Status.__members__.values())  # iterating an IntFlag skips the 0 member
    for bit in members:
        if bit.name not in meanings:
            raise ValueError(f"Status.{bit.name} has no meaning in fmu_controller.controller's status table")
        out.append(f"| {int(bit)} | `{bit.name}` | {_cell(meanings[bit.name])} |")
    unknown = set(meanings) - {b.name for b in members}
    if unknown:
        raise ValueError(f"the status table names {sorted(unknown)}, which Status does not define")
    out += ["", "Commands are always finite and inside the input box, whatever the status."]
    return "\n".join(out)


def cli_page() -> str:
    from cosim.cli import main

    previous = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = HELP_WIDTH
    try:
        parser = main.parser()
        out = ["# Command line", "",
               "Every command and option, generated from the argument parser (`cosim.cli.main.parser()`) at "
               "each build of this site. `python -m cosim` is the same as `rcci-cosim`; the exit codes are in "
               "[Commands](../guide/commands.md#exit-codes).", "",
               "```text", parser.format_help().rstrip(), "```", ""]
        for name, (help_text, sub) in main.subcommands(parser).items():
            out += [f"## {name}", "", _cell(help_text), "", "```text", sub.format_help().rstrip(), "```", ""]
    finally:
        if previous is None:
            del os.environ["COLUMNS"]
        else:
            os.environ["COLUMNS"] = previous
    return "\n".join(out)


def plant_model_page() -> str:
    text = (ROOT / "fmu_plant" / "MODEL.md").read_text(encoding="utf-8")
    # its source tags [lit][note] would read as Markdown reference links
    return re.sub(r"\[(lit|note|est|cal)\]", r"\\[\1\\]", text)


def changelog_page() -> str:
    return (ROOT / "CHANGELOG.md").read_text(encoding="utf-8")


def exit_codes_table() -> str:
    from cosim.runtime.exits import EXIT_MEANINGS

    return "\n".join(["| code | meaning |", "|---|---|",
                      *(f"| {code} | {_cell(meaning)} |" for code, meaning in sorted(EXIT_MEANINGS.items()))])


def _band(value: float) -> str:
    return f"{value:g}"


def regress_tolerances_table() -> str:
    """The default tolerance bands, one row per band (abs, rel) with its signals and their units (the
    contracts' units; ``time`` in s), the exact ones as ``exact``, and the band of any other column."""
    from cosim.loop.contract import CONTRACTS
    from cosim.tools.regress import DEFAULT_TOLERANCES, FALLBACK_TOLERANCE

    units = {"time": "s", **{p.name: p.unit for ports in CONTRACTS.values() for p in ports if p.unit}}
    bands: dict = {}
    for signal, band in DEFAULT_TOLERANCES.items():
        bands.setdefault(tuple(band), []).append(signal)
    lines = ["| signals | abs | rel |", "|---|---|---|"]
    for (abs_, rel), signals in sorted(bands.items(), key=lambda item: (item[0] == (0.0, 0.0), -item[0][0])):
        names = ", ".join(f"`{s}`" + (f" [{units[s]}]" if s in units else "") for s in signals)
        cells = ("exact", "exact") if (abs_, rel) == (0.0, 0.0) else (_band(abs_), _band(rel))
        lines.append(f"| {names} | {cells[0]} | {cells[1]} |")
    lines.append(f"| any other column | {_band(FALLBACK_TOLERANCE[0])} | {_band(FALLBACK_TOLERANCE[1])} |")
    return "\n".join(lines)


#: table name -> its generator, for the ``<!-- generated: NAME -->`` marks of hand-written pages
TABLES = {
    "exit-codes": exit_codes_table,
    "regress-tolerances": regress_tolerances_table,
}
GENERATED_MARK = re.compile(r"^<!-- generated: ([\w-]+) -->$", flags=re.M)


def fill_tables(markdown: str, where: str = "") -> str:
    """``markdown`` with each ``<!-- generated: NAME -->`` line replaced by the table :data:`TABLES` makes;
    ValueError for a name it does not know."""
    def table(match) -> str:
        name = match.group(1)
        if name not in TABLES:
            raise ValueError(f"{where}: <!-- generated: {name} -->: no such table (known: {', '.join(TABLES)})")
        return TABLES[name]()

    return GENERATED_MARK.sub(table, markdown)


#: generated page -> its generator
PAGES = {
    "reference/fmus.md": fmus_page,
    "reference/status.md": status_page,
    "reference/cli.md": cli_page,
    "design/plant-model.md": plant_model_page,
    "changelog.md": changelog_page,
}


def on_files(files, config):
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    for path, generate in PAGES.items():
        files.append(File.generated(config, path, content=generate()))
    return files


def on_page_markdown(markdown, page, config, files):
    return fill_tables(markdown, page.file.src_uri)
