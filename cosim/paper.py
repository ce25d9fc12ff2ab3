"""``rcci-cosim paper``: every scenario with the PSSC and the DSMC FMU, figures and a summary.

Writes ``<out>/<scenario>/<controller>.csv`` (+ ``.json``, ``_timing.csv``),
``<out>/<scenario>.png`` (the paper's layout: CA50, IMEP, SOI, FQ over the
engine cycle with target, admissible reference and input bounds) and
``<out>/summary.md``: our metrics per run and the paper's claims beside our
numbers (:func:`claims`). FMI only: the "lowest reachable IMEP" of Fig. 3 is
the IMEP the plant gives with FQ held at FQ_min (the DSMC run, saturated).
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Dict, List, Optional

import numpy as np
from cosim.results import read_results

from cosim import metrics as met
from cosim.isolation import DEFAULT_STEP_TIMEOUT, require_completed
from cosim.jobs import JobSpec, default_workers, run_jobs
from cosim.plotting import plot_runs
from cosim.scenario import load_scenario

SCENARIOS = ("fig2", "fig3", "fig4a", "fig4b", "fig5a", "fig5b")
CONTROLLERS = ("PSSC", "DSMC")
TITLES = {
    "fig2": "Fig. 2: CA50 and IMEP tracking, FQ_min = 15 mg/cycle",
    "fig3": "Fig. 3: the same targets with FQ_min = 19 mg/cycle (low IMEP unreachable)",
    "fig4a": "Fig. 4a: constant CA50 while IMEP steps",
    "fig4b": "Fig. 4b: constant IMEP (600 kPa) while CA50 steps",
    "fig5a": "Fig. 5a: Fig. 4a with cyclic variability and measurement noise",
    "fig5b": "Fig. 5b: Fig. 4b with cyclic variability and measurement noise",
}


def run_all(plant, controllers: Dict[str, Path], out_dir, scenarios=SCENARIOS, cycles: Optional[int] = None,
            order: Optional[str] = None, workers: Optional[int] = None,
            step_timeout: float = DEFAULT_STEP_TIMEOUT, echo=print) -> dict:
    """Run every scenario with every controller as jobs of :func:`cosim.jobs.run_jobs` (isolated workers);
    returns {scenario: {controller: metrics}}. A run that does not complete stops the command
    (:func:`cosim.isolation.require_completed`) once every run has ended."""
    out_dir = Path(out_dir)
    loaded = {name: load_scenario(name) for name in scenarios}
    specs = [JobSpec(str(sc.path), str(plant), str(fmu), str(out_dir / name), order=order, cycles=cycles,
                     stem=label, step_timeout=step_timeout)
             for name, sc in loaded.items() for label, fmu in controllers.items()]
    done = run_jobs(specs, workers=workers or default_workers())
    for r in done:
        require_completed(r)
    runs = iter(done)
    results: Dict[str, Dict[str, dict]] = {}
    for name, sc in loaded.items():
        csvs = []
        results[name] = {}
        for label in controllers:
            r = next(runs)
            results[name][label] = met.compute(r.csv)
            csvs.append(r.csv)
            echo(f"{name:6s} {label}: {r.cycles_done} cycles in {r.run['seconds']:.1f} s -> {r.csv}")
        png = plot_runs(csvs, out_dir / f"{name}.png", title=f"{TITLES.get(name, name)}\n({sc.description})"
                        if name not in TITLES else TITLES[name], labels=list(controllers))
        results[name]["_png"] = str(png)
    return results


def _segment(m: dict, output: str, cycle: int) -> dict:
    """The constant-target segment of ``output`` containing ``cycle``."""
    for seg in m["outputs"][output]["segments"]:
        if seg["cycle"] <= cycle <= seg["end_cycle"]:
            return seg
    raise KeyError(cycle)


def _window(csv: str, column: str, first: int, last: int) -> np.ndarray:
    data = read_results(csv)
    sel = (data["cycle"] >= first) & (data["cycle"] <= last)
    return np.asarray(data[column], float)[sel]


def _low_imep_segments(m: dict, limit: float = 595.0) -> List[dict]:
    return [s for s in m["outputs"]["IMEP"]["segments"] if s["target"] < limit]


def claims(results: dict) -> List[dict]:
    """The paper's claims with our numbers: rows of figure, quantity, PSSC, DSMC, paper, holds, note."""
    rows: List[dict] = []

    def add(fig, quantity, pssc, dsmc, paper, holds, note=""):
        rows.append(dict(figure=fig, quantity=quantity, PSSC=pssc, DSMC=dsmc, paper=paper, holds=bool(holds),
                         note=note))

    if "fig2" in results:
        p, d = results["fig2"]["PSSC"], results["fig2"]["DSMC"]
        for o in ("CA50", "IMEP"):
            po, do = p["outputs"][o]["max_overshoot_pct"], d["outputs"][o]["max_overshoot_pct"]
            add("2", f"max overshoot of {o} [% of step]", po, do, "PSSC 0, DSMC > 0 (first 10 cycles)",
                po <= 1.0 and po < do,
                "PSSC = DSMC: with admissible targets and no input at a bound the PSSC's optimum is the DSMC "
                "law (no reference preview in our FMUs)" if abs(po - do) < 0.5 else "")
    if "fig3" in results:
        p, d = results["fig3"]["PSSC"], results["fig3"]["DSMC"]
        low = _low_imep_segments(d)
        reach = [float(_window(d["csv"], "IMEP", s["end_cycle"] - 4, s["end_cycle"]).mean()) for s in low]
        add("3", "DSMC cycles with FQ at FQ_min", p["saturated_cycles"]["FQ"], d["saturated_cycles"]["FQ"],
            "DSMC saturates FQ", d["saturated_cycles"]["FQ"] >= 10)
        add("3", "IMEP steady-state error in the unreachable segments [kPa]",
            [round(s["ss_error"], 1) for s in _low_imep_segments(p)], [round(s["ss_error"], 1) for s in low],
            "DSMC keeps an IMEP error", all(abs(s["ss_error"]) > 10 for s in low))
        adm = [s["adm_end"] for s in _low_imep_segments(p)]
        add("3", "PSSC IMEP_adm at segment end vs lowest reachable IMEP (FQ = FQ_min) [kPa]",
            [round(a, 1) for a in adm], [round(r, 1) for r in reach], "IMEP_adm = lowest reachable IMEP",
            all(abs(a - r) < 15.0 for a, r in zip(adm, reach)))
        follow = [s["ss_error_adm"] for s in _low_imep_segments(p)]
        add("3", "PSSC IMEP - IMEP_adm at segment end [kPa]", [round(f, 1) for f in follow], None,
            "IMEP follows IMEP_adm", all(abs(f) < 10.0 for f in follow))
        add("3", "max overshoot of CA50 [% of step]", p["outputs"]["CA50"]["max_overshoot_pct"],
            d["outputs"]["CA50"]["max_overshoot_pct"], "PSSC none, DSMC overshoots",
            p["outputs"]["CA50"]["max_overshoot_pct"] < d["outputs"]["CA50"]["max_overshoot_pct"])
    if "fig4a" in results:
        p, d = results["fig4a"]["PSSC"], results["fig4a"]["DSMC"]
        pm, dm = p["outputs"]["CA50"]["mae"], d["outputs"]["CA50"]["mae"]
        add("4a", "mean |CA50 error| [CAD]", pm, dm, "PSSC 0.5, DSMC 2", pm < dm,
            "PSSC = DSMC: no constraint is active" if abs(pm - dm) < 0.01 else "")
    if "fig4b" in results:
        p, d = results["fig4b"]["PSSC"], results["fig4b"]["DSMC"]
        pw = _window(p["csv"], "IMEP", 41, 60)
        dw = _window(d["csv"], "IMEP", 41, 60)
        pe, de = float(np.mean(np.abs(pw - 600.0))), float(np.mean(np.abs(dw - 600.0)))
        add("4b", "mean |IMEP - 600| over cycles 41-60 [kPa]", pe, de, "DSMC loses IMEP, PSSC holds 600",
            pe < de and de > 10.0, "our plant's IMEP hardly depends on SOI (0.024 kPa/CAD): the CA50 drop does "
            "not disturb IMEP" if de < 10.0 else "")
        add("4b", "min IMEP over cycles 41-60 [kPa]", float(pw.min()), float(dw.min()), "DSMC drops, PSSC ~600",
            pw.min() > 590.0)
    for fig in ("fig5a", "fig5b"):
        if fig in results:
            p, d = results[fig]["PSSC"], results[fig]["DSMC"]
            add(fig[3:], "mean |IMEP error| [kPa]", p["outputs"]["IMEP"]["mae"], d["outputs"]["IMEP"]["mae"],
                "PSSC 11.4" if fig == "fig5b" else "-", fig != "fig5b" or p["outputs"]["IMEP"]["mae"] <= 11.4 * 1.5,
                "our cyclic variability is 25 kPa open loop (as the paper's) plus 5 kPa sensor noise; a "
                "per-cycle feedback cannot remove it")
            add(fig[3:], "mean |CA50 error| [CAD]", p["outputs"]["CA50"]["mae"], d["outputs"]["CA50"]["mae"],
                "PSSC 0.4" if fig == "fig5b" else "-", fig != "fig5b" or p["outputs"]["CA50"]["mae"] <= 0.4 * 1.5)
    return rows


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.3g}"
    if isinstance(v, list):
        return ", ".join(_fmt(x) for x in v)
    return str(v)


def summary_markdown(results: dict, rows: List[dict], header: str = "") -> str:
    lines = ["# rcci-cosim paper: our runs beside the paper's claims", ""]
    if header:
        lines += [header, ""]
    lines += ["## Claims", "", "| Fig. | quantity | PSSC | DSMC | paper | holds | note |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['figure']} | {r['quantity']} | {_fmt(r['PSSC'])} | {_fmt(r['DSMC'])} | {r['paper']} | "
                     f"{'yes' if r['holds'] else '**no**'} | {r['note']} |")
    lines += ["", "## Metrics per run", "",
              "| scenario | controller | CA50 MAE [CAD] | CA50 RMS | CA50 max overshoot [%] | IMEP MAE [kPa] | "
              "IMEP RMS | IMEP max overshoot [%] | saturated SOI / FQ [cycles] | status counts | "
              "solve time median / max [us] | figure |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, per in results.items():
        for label, m in per.items():
            if label.startswith("_"):
                continue
            c, i = m["outputs"]["CA50"], m["outputs"]["IMEP"]
            st = m.get("solve_time", {})
            lines.append(
                f"| {name} | {label} | {c['mae']:.3g} | {c['rms']:.3g} | {c['max_overshoot_pct']:.1f} | {i['mae']:.3g} | "
                f"{i['rms']:.3g} | {i['max_overshoot_pct']:.1f} | {m['saturated_cycles']['SOI']} / "
                f"{m['saturated_cycles']['FQ']} | {m.get('status_counts', {})} | "
                f"{st.get('median', 0) * 1e6:.0f} / {st.get('max', 0) * 1e6:.0f} | "
                f"[{name}.png]({name}.png) |")
    lines += ["", "Overshoot: largest excursion beyond the new target in % of the step (cosim/metrics.py); "
              "with cyclic variability (Fig. 5) it measures the noise, not the controller.", ""]
    return "\n".join(lines)


def write_summary(results: dict, out_dir, header: str = "") -> Path:
    rows = claims(results)
    out_dir = Path(out_dir)
    path = out_dir / "summary.md"
    path.write_text(summary_markdown(results, rows, header), encoding="utf-8")
    (out_dir / "summary.json").write_text(json.dumps({"claims": rows, "metrics": results}, indent=1, default=str)
                                          + "\n", encoding="utf-8")
    return path
