"""``rcci-cosim regress``: regression of exchanged FMUs against recorded reference results.

Record
------
``rcci-cosim regress --record DIR`` runs every scenario (default: all six of
``models/scenarios/``) with the plant and each controller (default: our
``RCCIEngine`` with ``PSSC`` and ``DSMC``) and stores::

    DIR/manifest.json               FMUs (path, SHA-256, GUID), scenarios, cycles, step order,
                                    tolerances, package versions, one entry per run
    DIR/scenarios/<scenario>.toml   the scenario files used (a rerun uses these copies)
    DIR/<scenario>/<controller>/<controller>.csv, .json   as ``rcci-cosim run`` writes them

The wall-clock ``*_timing.csv`` files are not kept (machine-dependent, never compared).

Compare
-------
``rcci-cosim regress --baseline DIR [--plant FMU] [--controller FMU] [--map FILE]``
reruns the recorded runs with the exchanged FMU(s) (the side not exchanged is
our FMU of the baseline's name, built if missing) and compares every signal
(every column of the baseline CSV) cycle by cycle inside a tolerance band::

    |y - y_ref| <= abs + rel * |y_ref|

per signal (:data:`DEFAULT_TOLERANCES`; the manifest's tolerances override
them, ``--tolerance SIGNAL=ABS,REL`` overrides both). Before any run the
candidates are checked against the interface contracts
(:func:`cosim.loop.contract.interface_problems`, through the map).

Each run is a job of :func:`cosim.runtime.jobs.run_jobs` (the runner ``campaign``
uses too: a regression is a campaign compared against a baseline), in an
isolated worker process: a candidate that crashes or hangs is a failing run,
not the end of the regression. pythonfmu FMUs of one model share their Python
modules inside a process (``sys.modules``), so a worker is reused only for the
same FMU versions (:mod:`cosim.runtime.isolation`).

Exit codes: 0 every signal of every run inside its band; 1 a signal outside
its band, a missing signal or cycle, or a failing candidate run; 2 unusable
input (no baseline, bad tolerance syntax, missing FMU, an FMU that does not
fulfil its contract), with a one-line message (the contract mismatches as a
list).
"""
from __future__ import annotations

import csv
import json
import math
import platform
import shutil
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from cosim.runtime.isolation import DEFAULT_STEP_TIMEOUT
from cosim.runtime.jobs import JobResult, JobSpec, run_jobs

FORMAT = "rcci-cosim-regress/1"
MANIFEST = "manifest.json"
DEFAULT_CONTROLLERS = ("PSSC", "DSMC")
DEFAULT_SCENARIOS = ("fig2", "fig3", "fig4a", "fig4b", "fig5a", "fig5b")

#: signal -> (abs, rel). Bands are ~1 % of each quantity's measurement resolution
#: (CA50 0.1 CAD, IMEP ~1 kPa, ...): 8+ orders of magnitude above the float noise of
#: a rerun on another CPU/BLAS (1e-12 relative and below), and far below any change a
#: user would call a change in behaviour. Integer signals (cycle, status, misfire)
#: and the targets (inputs of the loop) must match exactly.
DEFAULT_TOLERANCES: Dict[str, Tuple[float, float]] = {
    "time": (1e-9, 0.0),         # s
    "cycle": (0.0, 0.0),
    "CA50_ref": (0.0, 0.0), "IMEP_ref": (0.0, 0.0),  # targets: the scenario, exact
    "CA50": (1e-3, 1e-5), "CA50_adm": (1e-3, 1e-5), "SOC": (1e-3, 1e-5),   # CAD
    "SOI": (1e-3, 1e-5),         # CAD bTDC
    "IMEP": (1e-2, 1e-5), "IMEP_adm": (1e-2, 1e-5),                        # kPa
    "P_soc": (1e-2, 1e-5), "P_soc_est": (1e-2, 1e-5),                      # kPa
    "T_soc": (1e-2, 1e-5), "T_soc_est": (1e-2, 1e-5),                      # K
    "FQ": (1e-4, 1e-5),          # mg/cycle
    "status": (0.0, 0.0), "misfire": (0.0, 0.0),
}
#: any other column
FALLBACK_TOLERANCE = (1e-6, 1e-6)


class RegressError(ValueError):
    """Unusable input (exit 2)."""


# -- tolerances -----------------------------------------------------------------------
def parse_tolerances(items: Optional[Sequence[str]]) -> Dict[str, Tuple[float, float]]:
    """``["CA50=0.01,1e-4", ...]`` -> {"CA50": (0.01, 1e-4)}; RegressError on bad syntax."""
    out: Dict[str, Tuple[float, float]] = {}
    for item in items or ():
        name, sep, spec = item.partition("=")
        parts = spec.split(",")
        try:
            if not sep or not name.strip() or len(parts) != 2:
                raise ValueError
            a, r = float(parts[0]), float(parts[1])
            if not (a >= 0 and r >= 0) or math.isnan(a) or math.isnan(r):
                raise ValueError
        except ValueError:
            raise RegressError(f"--tolerance {item!r}: expected SIGNAL=ABS,REL with numbers >= 0, "
                               "e.g. CA50=0.01,1e-4") from None
        out[name.strip()] = (a, r)
    return out


def tolerance_for(name: str, tolerances: Mapping[str, Tuple[float, float]]) -> Tuple[float, float]:
    return tuple(tolerances.get(name, DEFAULT_TOLERANCES.get(name, FALLBACK_TOLERANCE)))  # type: ignore[return-value]


# -- the runs ------------------------------------------------------------------------------
def _run_all(specs: List[JobSpec], workers: int) -> List[JobResult]:
    """Run the jobs on the shared runner (:func:`cosim.runtime.jobs.run_jobs`), each into an emptied folder."""
    for spec in specs:
        if Path(spec.out).exists():
            shutil.rmtree(spec.out)
    return run_jobs(specs, workers=workers)


def controller_labels(values: Sequence[str]) -> Dict[str, str]:
    """--record --controller values -> label (our name, else the FMU's modelName); RegressError on a duplicate."""
    from cosim.tools.build import OUR_CONTROLLERS
    from cosim.fmi.fmu_io import read_description

    labels: Dict[str, List[str]] = {}
    for value in values:
        label = value if value in OUR_CONTROLLERS else read_description(value).modelName
        labels.setdefault(label, []).append(value)
    dup = {label: given for label, given in labels.items() if len(given) > 1}
    if dup:
        raise RegressError("--controller: the baseline labels each controller by its model name, and "
                         + "; ".join(f"{', '.join(given)} share the label {label!r}" for label, given in dup.items())
                         + ": give each model once")
    return {given[0]: label for label, given in labels.items()}


# -- record -----------------------------------------------------------------------------
def record_inputs(plant=None, controllers: Optional[Sequence[str]] = None, scenarios: Optional[Sequence[str]] = None,
                  *, fmus=None, cmap: Optional[Path] = None) -> Tuple[Path, Dict[str, object], List[str]]:
    """What a recording runs: the plant FMU (default ours), the controllers by label (PSSC, DSMC, PSSC+ or
    paths; default :data:`DEFAULT_CONTROLLERS`), the scenarios (default :data:`DEFAULT_SCENARIOS`); our FMUs
    built into ``fmus`` (default models/fmu/) if missing, our controllers for each scenario
    (:func:`cosim.tools.build.controller_for`: a native controller's variant). Every scenario's FMUs are
    checked against their interface contracts through ``cmap`` before anything runs (FMUError/ValueError:
    unusable input). The controllers come back by label: a :class:`cosim.tools.build.ControllerFMU` per
    scenario."""
    from cosim.loop.plan import require_interfaces
    from cosim.loop.scenario import load_map, load_scenario
    from cosim.tools import build as build_mod

    fmus = Path(fmus) if fmus else Path(build_mod.DEFAULT_OUT)
    plant = build_mod.plant_fmu(plant, fmus)
    given = controller_labels(controllers) if controllers else {c: c for c in DEFAULT_CONTROLLERS}
    scenarios = list(scenarios or DEFAULT_SCENARIOS)
    links = load_map(cmap) if cmap else {}
    ctrls: Dict[str, Dict[str, object]] = {label: {} for label in given.values()}
    for sc in scenarios:
        loaded = load_scenario(sc)
        for value, label in given.items():
            ctrls[label][sc] = build_mod.controller_for(value, loaded, None, fmus)
        require_interfaces(plant, [ctrls[label][sc].path for label in ctrls], loaded, links)
    return plant, ctrls, scenarios


def _fmu_info(path: Path) -> dict:
    from cosim.fmi.fmu_io import read_description, sha256

    md = read_description(path)
    return {"path": str(path), "sha256": sha256(path), "modelName": md.modelName, "guid": md.guid,
            "generationTool": md.generationTool}


def record(out_dir, plant: Path, controllers: Mapping[str, object], scenarios: Sequence[str], *,
           cycles: Optional[int] = None, order: Optional[str] = None, cmap: Optional[Path] = None,
           tolerances: Optional[Mapping[str, Tuple[float, float]]] = None, jobs: int = 1,
           step_timeout: float = DEFAULT_STEP_TIMEOUT, echo=print) -> dict:
    """Record the baseline (see the module doc); returns the manifest. Raises RegressError on a failed run.
    ``controllers``: label -> FMU path, or scenario -> :class:`cosim.tools.build.ControllerFMU`
    (:func:`record_inputs`); the manifest names the label's first FMU, an entry whose FMU differs its own."""
    from cosim.loop.master import package_versions
    from cosim.loop.scenario import find_scenario, load_scenario

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "scenarios").mkdir(exist_ok=True)
    entries, jobs_list = [], []
    for name in scenarios:
        src = find_scenario(name)
        sc = load_scenario(src)
        copy = out_dir / "scenarios" / f"{sc.name}.toml"
        shutil.copyfile(src, copy)
        for label, ctrl in controllers.items():
            rel = f"{sc.name}/{label}"
            chosen = _chosen(ctrl, name)
            entry = {"scenario": sc.name, "controller": label, "dir": rel, "scenario_file": f"scenarios/{sc.name}.toml"}
            if chosen.path != _chosen(ctrl, scenarios[0]).path:
                entry["controller_fmu"] = {**_fmu_info(chosen.path), "variant": chosen.variant}
            entries.append(entry)
            jobs_list.append(JobSpec(str(copy), str(plant), str(chosen.path), str(out_dir / rel), order=order,
                                     cycles=cycles, map=str(cmap) if cmap else None, step_timeout=step_timeout,
                                     controller_variant=chosen.variant))
    for entry, outcome in zip(entries, _run_all(jobs_list, jobs)):
        if not outcome.ok:
            raise RegressError(f"recording {entry['dir']} failed: {outcome.error}")
        for timing in Path(outcome.spec.out).glob("*_timing.csv"):
            timing.unlink()
        csv = Path(outcome.csv)
        meta = json.loads(csv.with_suffix(".json").read_text())
        entry["csv"] = str(csv.relative_to(out_dir))
        entry["cycles"] = meta["cycles_done"]
        entry["order"] = meta["order"]
        echo(f"recorded {entry['dir']}: {meta['cycles_done']} cycles ({meta['order']})")
    manifest = {
        "format": FORMAT,
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "plant": _fmu_info(plant),
        "controllers": {label: _fmu_info(_chosen(c, scenarios[0]).path) for label, c in controllers.items()},
        "map": str(cmap) if cmap else None,
        "scenarios": [e["scenario"] for e in entries[::max(1, len(controllers))]],
        "cycles": cycles, "order": order or "gauss-seidel",
        "tolerances": {k: list(v) for k, v in {**DEFAULT_TOLERANCES, **(tolerances or {})}.items()},
        "tolerance_rule": "|y - y_ref| <= abs + rel * |y_ref|",
        "entries": entries,
        "versions": package_versions(), "platform": platform.platform(),
    }
    (out_dir / MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n", encoding="utf-8")
    return manifest


def _chosen(controller, scenario: str):
    """The :class:`cosim.tools.build.ControllerFMU` of ``scenario``: ``controller`` is one per scenario
    (:func:`record_inputs`) or a path for every scenario."""
    from cosim.tools.build import ControllerFMU

    return controller[scenario] if isinstance(controller, Mapping) else ControllerFMU(Path(controller))


def load_manifest(baseline) -> dict:
    path = Path(baseline) / MANIFEST
    if not Path(baseline).is_dir():
        raise RegressError(f"{baseline}: no such baseline folder (record one with 'rcci-cosim regress --record DIR')")
    if not path.is_file():
        raise RegressError(f"{baseline}: no {MANIFEST}: not a baseline recorded by 'rcci-cosim regress --record'")
    try:
        manifest = json.loads(path.read_text())
    except ValueError as exc:
        raise RegressError(f"{path}: not valid JSON: {exc}") from None
    if manifest.get("format") != FORMAT or not isinstance(manifest.get("entries"), list):
        raise RegressError(f"{path}: not a manifest of format {FORMAT}")
    return manifest


# -- compare ------------------------------------------------------------------------------
@dataclass
class SignalResult:
    name: str
    ok: bool
    max_dev: float = 0.0
    cycle: Optional[int] = None  # cycle of the largest deviation
    first_fail: Optional[int] = None
    n_fail: int = 0
    tol: Tuple[float, float] = (0.0, 0.0)
    note: str = ""


@dataclass
class RunComparison:
    scenario: str
    controller: str
    ok: bool
    signals: List[SignalResult] = field(default_factory=list)
    problems: List[str] = field(default_factory=list)  # whole-run problems (failed run, missing cycles)
    ref_csv: Optional[Path] = None
    cand_csv: Optional[Path] = None
    pngs: List[Path] = field(default_factory=list)


def _column(data, name) -> np.ndarray:
    return np.asarray(data[name], dtype=float)


def compare_csv(ref_csv, cand_csv, tolerances: Mapping[str, Tuple[float, float]] = {},  # noqa: B006
                ignore: Sequence[str] = ()) -> Tuple[List[SignalResult], List[str]]:
    """Per-signal comparison of two result CSVs (see the module doc); also whole-run problems."""
    from cosim.loop.results import read_results

    ref = read_results(ref_csv)
    cand = read_results(cand_csv) if cand_csv is not None and Path(cand_csv).is_file() else None
    problems: List[str] = []
    n_ref = len(ref)
    n_cand = 0 if cand is None else len(cand)
    if n_cand < n_ref:
        problems.append(f"the candidate run has {n_cand} of the baseline's {n_ref} cycles")
    elif n_cand > n_ref:
        problems.append(f"the candidate run has {n_cand} cycles, the baseline {n_ref}")
    n = min(n_ref, n_cand)
    cycles = _column(ref, "cycle").astype(int) if "cycle" in ref.dtype.names else np.arange(1, n_ref + 1)
    results = []
    for name in ref.dtype.names:
        if name in ignore:
            continue
        tol = tolerance_for(name, tolerances)
        if cand is None or name not in cand.dtype.names:
            results.append(SignalResult(name, False, math.inf, None, None, n_ref, tol, "missing in the candidate"))
            continue
        y_ref, y = _column(ref, name)[:n], _column(cand, name)[:n]
        both_nan = np.isnan(y_ref) & np.isnan(y)
        dev = np.where(both_nan, 0.0, np.abs(y - y_ref))
        dev = np.where(np.isnan(dev), np.inf, dev)
        band = tol[0] + tol[1] * np.abs(np.nan_to_num(y_ref))
        bad = dev > band
        if n == 0:
            results.append(SignalResult(name, False, math.inf, None, None, n_ref, tol, "no cycles to compare"))
            continue
        i = int(np.argmax(dev))
        fails = np.flatnonzero(bad)
        results.append(SignalResult(name, not fails.size and n == n_ref, float(dev[i]),
                                    int(cycles[i]) if dev[i] > 0 else None,
                                    int(cycles[fails[0]]) if fails.size else None, int(fails.size), tol,
                                    "" if n == n_ref else f"compared {n} of {n_ref} cycles"))
    return results, problems


def _fmt(x: float) -> str:
    if x is None:
        return "-"
    if math.isinf(x):
        return "inf"
    return f"{x:.3g}" if x != 0 else "0"


def format_table(c: RunComparison) -> str:
    failed = [s for s in c.signals if not s.ok]
    head = (f"{c.scenario} / {c.controller}: {'PASS' if c.ok else 'FAIL'} "
            f"({len(c.signals) - len(failed)} of {len(c.signals)} signals inside their band)")
    lines = [head] + [f"  ! {p}" for p in c.problems]
    lines.append(f"  {'signal':<10} {'result':<6} {'max |dev|':>10} {'at cycle':>8} {'first fail':>10} "
                 f"{'cycles out':>10}  band (abs + rel*|ref|)")
    for s in c.signals:
        lines.append(f"  {s.name:<10} {'pass' if s.ok else 'FAIL':<6} {_fmt(s.max_dev):>10} "
                     f"{s.cycle if s.cycle is not None else '-':>8} "
                     f"{s.first_fail if s.first_fail is not None else '-':>10} {s.n_fail:>10}  "
                     f"{_fmt(s.tol[0])} + {_fmt(s.tol[1])}*|ref|" + (f"  ({s.note})" if s.note else ""))
    return "\n".join(lines)


def _plot_signal(c: RunComparison, s: SignalResult, png: Path) -> Optional[Path]:
    from cosim.loop.results import read_results

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cosim.tools.plotting import LABELS

    ref = read_results(c.ref_csv)
    cand = read_results(c.cand_csv) if c.cand_csv is not None and c.cand_csv.is_file() else None
    if cand is None or s.name not in cand.dtype.names:
        return None
    n = min(len(ref), len(cand))
    k = _column(ref, "cycle")[:n] if "cycle" in ref.dtype.names else np.arange(1, n + 1)
    y_ref, y = _column(ref, s.name)[:n], _column(cand, s.name)[:n]
    band = s.tol[0] + s.tol[1] * np.abs(y_ref)
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True, gridspec_kw={"height_ratios": [2, 1]})
    a1.plot(k, y_ref, "k-", lw=1.8, drawstyle="steps-mid", label="baseline")
    a1.plot(k, y, color="tab:red", lw=1.1, drawstyle="steps-mid", label="candidate")
    a1.fill_between(k, y_ref - band, y_ref + band, color="0.6", alpha=0.4, step="mid", label="tolerance band")
    a1.set_ylabel(LABELS.get(s.name, s.name))
    a1.legend(loc="best", fontsize="small")
    a1.grid(True, alpha=0.3)
    a2.plot(k, y - y_ref, color="tab:red", lw=1.0, drawstyle="steps-mid", label="candidate - baseline")
    a2.fill_between(k, -band, band, color="0.6", alpha=0.4, step="mid")
    if s.cycle is not None:
        a2.axvline(s.cycle, color="tab:blue", ls=":", lw=1.0, label=f"max |dev| at cycle {s.cycle}")
    a2.set_ylabel("deviation")
    a2.set_xlabel("engine cycle")
    a2.legend(loc="best", fontsize="small")
    a2.grid(True, alpha=0.3)
    fig.suptitle(f"{c.scenario} / {c.controller}: {s.name} outside its band from cycle {s.first_fail} "
                 f"(max |dev| {_fmt(s.max_dev)} at cycle {s.cycle})", fontsize="medium")
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=100)
    plt.close(fig)
    return png


@dataclass
class Report:
    comparisons: List[RunComparison]
    markdown: Optional[Path]
    notes: List[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return all(c.ok for c in self.comparisons)


def _resolve_ours(name: str, fmus=None, scenario=None):
    """Our FMU the baseline names by model: the engine's path (native or pythonfmu, build_mod.fmu_kind), or a
    controller's :class:`cosim.tools.build.ControllerFMU` for ``scenario`` (a native controller's variant)."""
    from cosim.tools import build as build_mod

    if name not in build_mod.SPECS:
        raise RegressError(f"the baseline's FMU {name!r} is not one of ours ({', '.join(build_mod.SPECS)}): "
                           f"give it with --plant/--controller")
    if name == "RCCIEngine":
        return build_mod.plant_fmu(None, fmus)
    return build_mod.controller_for(name, scenario, None, fmus)


def _require_signals(baseline: Path, entries, names: Sequence[str]) -> None:
    """RegressError unless every signal ``--tolerance``/``--ignore`` names is a column of the baseline's CSVs
    (a misspelt name would silently leave the default band in place)."""
    if not names:
        return
    columns: Dict[str, None] = {}
    for e in entries:
        try:
            with open(baseline / e["csv"], encoding="utf-8", newline="") as f:
                columns.update(dict.fromkeys(next(csv.reader(f), [])))
        except OSError:
            continue  # reported where the run is compared
    unknown = [n for n in dict.fromkeys(names) if n not in columns]
    if unknown:
        raise RegressError(f"--tolerance/--ignore: signal(s) {', '.join(unknown)} not in the baseline {baseline} "
                           f"(its signals: {', '.join(columns)})")


def compare(baseline, *, plant: Optional[Path] = None, controller=None,
            cmap: Optional[Path] = None, scenarios: Optional[Sequence[str]] = None,
            tolerances: Optional[Mapping[str, Tuple[float, float]]] = None, ignore: Sequence[str] = (),
            report_dir=None, compare_to: Optional[str] = None, jobs: int = 1, fmus=None,
            step_timeout: float = DEFAULT_STEP_TIMEOUT, echo=print) -> Report:
    """Rerun the baseline's runs with the exchanged FMU(s) and compare (see the module doc). ``controller``:
    the candidate, an FMU path or our controller's name (then, as for the baseline's own controllers, each
    scenario's FMU is :func:`cosim.tools.build.controller_for`'s)."""
    from cosim.fmi.fmu_io import read_description, sha256
    from cosim.loop.plan import require_interfaces
    from cosim.loop.scenario import load_map, load_scenario
    from cosim.tools.build import OUR_CONTROLLERS, controller_for

    baseline = Path(baseline)
    manifest = load_manifest(baseline)
    tol = {k: tuple(v) for k, v in manifest.get("tolerances", {}).items()}
    tol.update(tolerances or {})
    entries = list(manifest["entries"])
    known_sc = sorted({e["scenario"] for e in entries})
    if scenarios:
        unknown = [s for s in scenarios if s not in known_sc]
        if unknown:
            raise RegressError(f"scenario(s) {', '.join(unknown)} not in the baseline {baseline} "
                               f"(it has {', '.join(known_sc)})")
        entries = [e for e in entries if e["scenario"] in scenarios]
    _require_signals(baseline, entries, [*(tolerances or {}), *ignore])
    labels = sorted({e["controller"] for e in entries}, key=[e["controller"] for e in entries].index)
    links = load_map(cmap) if cmap else {}
    notes: List[str] = []
    if controller is not None:
        ours = str(controller) in OUR_CONTROLLERS or str(controller) in OUR_CONTROLLERS.values()
        model = OUR_CONTROLLERS.get(str(controller), str(controller)) if ours else None
        model = model or read_description(controller).modelName  # one-line error for a missing or unreadable file
        label = compare_to or (model if model in labels else labels[0] if len(labels) == 1 else None)
        if label is None or label not in labels:
            raise RegressError(f"candidate controller {controller} (model {model!r}) has no runs in the "
                               f"baseline (controllers {', '.join(labels)}): choose one with --compare-to")
        entries = [e for e in entries if e["controller"] == label]
        labels = [label]
    if not entries:
        raise RegressError(f"{baseline}: no runs to compare")
    plant_path = Path(plant) if plant is not None else _resolve_ours(manifest["plant"]["modelName"], fmus)
    loaded = {f: load_scenario(baseline / f) for f in dict.fromkeys(e["scenario_file"] for e in entries)}
    chosen = {(e["scenario_file"], e["controller"]): _resolve_ours(
        manifest["controllers"][e["controller"]]["modelName"], fmus, loaded[e["scenario_file"]])
        if controller is None else controller_for(str(controller), loaded[e["scenario_file"]], None, fmus)
        for e in entries}
    # interface check of the candidates before any run, with each scenario's engine cycle as the master steps it
    for scenario_file, sc in loaded.items():
        require_interfaces(plant_path, [c.path for (f, _), c in chosen.items() if f == scenario_file], sc, links)
    used = dict.fromkeys((lab, c.path) for (_, lab), c in chosen.items())
    for role, path, ref in [("plant", plant_path, manifest["plant"])] + \
            [("controller", path, manifest["controllers"][lab]) for lab, path in used]:
        digest = sha256(path)
        same = "the baseline's FMU" if digest == ref.get("sha256") else f"baseline had sha256 {ref.get('sha256', '?')[:12]}"
        notes.append(f"{role}: {path} (sha256 {digest[:12]}; {same})")
    for n_ in notes:
        echo(n_)

    report_dir = Path(report_dir) if report_dir is not None else Path("results") / "regress"
    report_dir.mkdir(parents=True, exist_ok=True)
    runs = report_dir / "runs"
    order = manifest.get("order")
    specs = []
    for e in entries:
        c = chosen[(e["scenario_file"], e["controller"])]
        specs.append(JobSpec(str(baseline / e["scenario_file"]), str(plant_path), str(c.path),
                             str(runs / e["scenario"] / e["controller"]), order=order, cycles=manifest.get("cycles"),
                             map=str(cmap) if cmap else None, step_timeout=step_timeout, controller_variant=c.variant))
    comparisons = []
    for e, outcome in zip(entries, _run_all(specs, jobs)):
        if outcome.status == "unusable":
            raise RegressError(f"rerun of {e['dir']}: {outcome.error}")
        ref_csv = baseline / e["csv"]
        if not ref_csv.is_file():
            raise RegressError(f"{ref_csv}: no such file (baseline incomplete)")
        cand_csv = Path(outcome.csv) if outcome.csv else None
        signals, problems = compare_csv(ref_csv, cand_csv, tol, ignore)
        if not outcome.ok:
            how = {"timeout": "hung", "interrupted": "was interrupted"}.get(outcome.status, outcome.status)
            problems.insert(0, f"the candidate run {how} (exit {outcome.exit_code}): {outcome.error}")
        c = RunComparison(e["scenario"], e["controller"], not problems and all(s.ok for s in signals),
                          signals, problems, ref_csv, cand_csv)
        for s in signals:
            if not s.ok:
                png = _plot_signal(c, s, report_dir / f"{c.scenario}_{c.controller}_{s.name}.png")
                if png is not None:
                    c.pngs.append(png)
        comparisons.append(c)
        echo(format_table(c))
    report = Report(comparisons, report_dir / "report.md", notes)
    _write_markdown(report, baseline, manifest)
    return report


def _write_markdown(report: Report, baseline: Path, manifest: dict) -> None:
    ok = sum(c.ok for c in report.comparisons)
    lines = [f"# Regression against `{baseline}`", "",
             f"**{'PASS' if report.ok else 'FAIL'}**: {ok} of {len(report.comparisons)} runs inside their "
             f"tolerance bands (`{manifest.get('tolerance_rule', '|y - y_ref| <= abs + rel*|y_ref|')}`).", ""]
    lines += [f"- {n}" for n in report.notes] + [""]
    for c in report.comparisons:
        lines += [f"## {c.scenario} / {c.controller}: {'PASS' if c.ok else 'FAIL'}", ""]
        lines += [f"- {p}" for p in c.problems]
        if c.problems:
            lines.append("")
        lines += ["| signal | result | max abs dev | at cycle | first fail | cycles out | abs | rel |",
                  "|---|---|---|---|---|---|---|---|"]
        for s in c.signals:
            lines.append(f"| {s.name} | {'pass' if s.ok else '**FAIL**'} | {_fmt(s.max_dev)} | "
                         f"{s.cycle if s.cycle is not None else '-'} | "
                         f"{s.first_fail if s.first_fail is not None else '-'} | {s.n_fail} | "
                         f"{_fmt(s.tol[0])} | {_fmt(s.tol[1])} |" + (f" {s.note}" if s.note else ""))
        lines.append("")
        for png in c.pngs:
            lines += [f"![{png.stem}]({png.name})", ""]
        if c.cand_csv is not None:
            lines += [f"Candidate run: `{c.cand_csv}`; baseline: `{c.ref_csv}`.", ""]
    report.markdown.write_text("\n".join(lines), encoding="utf-8")
