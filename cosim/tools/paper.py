"""``rcci-cosim paper``: every scenario with the PSSC, the DSMC and the PSSC+ FMU, figures and a summary.

Our master gives each controller the reference preview and sets its
``preview`` to its horizon (cosim/loop/plan.py): the DSMC then uses Eq. 7 as
printed, the PSSC Eq. 20 along the previewed targets, the PSSC+ its preset
(fmu_controller/psscplus_fmu.py). ``--preview K`` sets it for all three.

Writes ``<out>/<scenario>/<controller>.csv`` (+ ``.json``, ``_timing.csv``),
``<out>/<scenario>.png`` (the paper's layout: CA50, IMEP, SOI, FQ over the
engine cycle with target, admissible reference and input bounds) and
``<out>/summary.md``: our metrics per run and the paper's claims beside our
numbers (:func:`claims`: each against the threshold its paper column states, a verdict yes, partly or
no; for the figures whose text claims no overshoot, :data:`NO_OVERSHOOT_FIGS`, also the PSSC without
preview, ``PSSC_preview0.csv``, so the note can tell what the preview adds). FMI only: the "lowest
reachable IMEP" of Fig. 3 is the IMEP the plant gives with FQ held at FQ_min (the DSMC run, saturated);
the "ideal open loop" of Fig. 5 holds, in each segment, the steady inputs that
give its target (the noise-free PSSC+ run's inputs at the segment's end) on
the plant with the same variability and seed (:func:`ideal_open_loop`).
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Dict, List, Optional

import numpy as np
from cosim.loop.results import read_results

from cosim.loop import metrics as met
from cosim.runtime import isolation
from cosim.fmi.fmu_io import read_description
from cosim.runtime.isolation import DEFAULT_STEP_TIMEOUT, require_completed
from cosim.runtime.jobs import JobSpec, default_workers, run_job, run_jobs
from cosim.tools.openloop import run_openloop
from cosim.tools.plotting import plot_runs
from cosim.loop.scenario import load_scenario

SCENARIOS = ("fig2", "fig3", "fig4a", "fig4b", "fig5a", "fig5b")
CONTROLLERS = ("PSSC", "DSMC", "PSSC+")
TITLES = {
    "fig2": "Fig. 2: CA50 and IMEP tracking, FQ_min = 15 mg/cycle",
    "fig3": "Fig. 3: the same targets with FQ_min = 19 mg/cycle (low IMEP unreachable)",
    "fig4a": "Fig. 4a: constant CA50 while IMEP steps",
    "fig4b": "Fig. 4b: constant IMEP (600 kPa) while CA50 steps",
    "fig5a": "Fig. 5a: Fig. 4a with cyclic variability and measurement noise",
    "fig5b": "Fig. 5b: Fig. 4b with cyclic variability and measurement noise",
}


def run_all(plant, controllers: Dict[str, Path], out_dir, scenarios=SCENARIOS, cycles: Optional[int] = None,
            order: Optional[str] = None, workers: Optional[int] = None, echo=print,
            preview: Optional[int] = None, step_timeout: float = DEFAULT_STEP_TIMEOUT) -> dict:
    """Run every scenario with every controller as jobs of :func:`cosim.runtime.jobs.run_jobs` (isolated workers);
    returns {scenario: {controller: metrics}}. A run that does not complete stops the command
    (:func:`cosim.runtime.isolation.require_completed`) once every run has ended."""
    out_dir = Path(out_dir)
    loaded = {name: load_scenario(name) for name in scenarios}
    specs = [JobSpec(str(sc.path), str(plant), str(fmu), str(out_dir / name), order=order, cycles=cycles,
                     preview=preview, step_timeout=step_timeout)  # files named by the model, as `run` names them
             for name, sc in loaded.items() for fmu in controllers.values()]
    unpreviewed = [name for name in loaded if name in NO_OVERSHOOT_FIGS and "PSSC" in controllers and preview != 0]
    specs += [JobSpec(str(loaded[name].path), str(plant), str(controllers["PSSC"]), str(out_dir / name), order=order,
                      cycles=cycles, stem=UNPREVIEWED, preview=0, step_timeout=step_timeout) for name in unpreviewed]
    done = run_jobs(specs, workers=workers or default_workers())
    for r in done:
        require_completed(r)
    runs = iter(done)
    extra = {name: met.compute(r.csv) for name, r in zip(unpreviewed, done[len(done) - len(unpreviewed):])}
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
        if sc.plant and PLUS in controllers:
            results[name]["_ideal"] = ideal_open_loop(plant, controllers[PLUS], sc, out_dir / name, cycles)
        if name in extra:
            results[name]["_" + UNPREVIEWED] = extra[name]
    return results


PLUS = "PSSC+"
#: a claim of no overshoot holds where the overshoot stays below this share of the step [%]; "overshoots": at least it
NO_OVERSHOOT_PCT = 1.0
#: the figures whose text claims no overshoot for the PSSC (Fig. 2: "PSSC 0"; Fig. 3: "overshoot-free performance for
#: both desired trajectories"); ``run_all`` also runs their PSSC without preview, the stem below, to tell its share
NO_OVERSHOOT_FIGS = ("fig2", "fig3")
UNPREVIEWED = "PSSC_preview0"
NOISE = ("cv_CA50", "cv_IMEP", "noise_CA50", "noise_IMEP")


def ideal_open_loop(plant, controller, sc, out_dir, cycles=None) -> dict:
    """Fig. 5's reference: the steady inputs that give each target, held open loop with the same seed.

    The inputs: the mean over the last 5 cycles of each segment of a run of ``controller`` (PSSC+,
    offset-free) with the plant's variability and noise off (settled on each reachable target) and
    ``preview`` 0 (with preview its move cost starts the next step within those 5 cycles).
    Returns the open-loop run's metrics (``cosim.loop.metrics``) and the inputs per segment."""
    out_dir = Path(out_dir)
    quiet = [f"plant.{k}=0.0" for k in NOISE if k in sc.plant]
    r = require_completed(run_job(JobSpec(str(sc.path), str(plant), str(controller), str(out_dir / "noise_free"),
                                          cycles=cycles, set=quiet, preview=0, progress=False)))
    data = read_results(r.csv)
    ref = {o: np.asarray(data[f"{o}_ref"], float) for o in ("CA50", "IMEP")}
    change = np.flatnonzero((np.diff(ref["CA50"]) != 0) | (np.diff(ref["IMEP"]) != 0)) + 1
    bounds = [0, *change.tolist(), len(ref["CA50"])]
    schedule, inputs = [], []
    soi = np.asarray(data["SOI"], float)
    fq = np.asarray(data["FQ"], float)
    for a, b in zip(bounds[:-1], bounds[1:]):
        u = (float(soi[b - 5:b].mean()), float(fq[b - 5:b].mean()))
        inputs.append(u)
        schedule.append((b - a, u[0], u[1]))
    params = {**sc.operating, **({"seed": sc.seed} if sc.seed is not None else {}), **sc.plant}
    start = {v.name: float(v.start) for v in read_description(plant).modelVariables if v.name in ("SOI", "FQ")}
    schedule = [(n, soi - start["SOI"], fq - start["FQ"]) for n, soi, fq in schedule]   # offsets, as openloop takes
    csv = out_dir / "ideal_open_loop.csv"
    isolation.call(run_openloop, {"plant_path": plant, "csv_path": csv, "schedule": schedule,
                                                   "parameters": params}, {"plant": plant}, csv=csv)
    ol = read_results(csv)
    n = len(ol["CA50"])
    out = {"inputs": inputs, "csv": str(csv)}
    for o in ("CA50", "IMEP"):
        out[o] = {"mae": float(np.mean(np.abs(np.asarray(ol[o], float) - ref[o][:n])))}
    return out


def _window(csv: str, column: str, first: int, last: int) -> np.ndarray:
    data = read_results(csv)
    sel = (data["cycle"] >= first) & (data["cycle"] <= last)
    return np.asarray(data[column], float)[sel]


def _low_imep_segments(m: dict, limit: float = 595.0) -> List[dict]:
    return [s for s in m["outputs"]["IMEP"]["segments"] if s["target"] < limit]


EQUAL = ("PSSC = DSMC: with preview, where nothing binds, Eq. 20's optimum is the DSMC law with preview "
         "(cost 0 on its trajectory; fmu_controller/pssc.py), so Eq. 20's cost alone cannot react earlier")


def verdict(parts) -> str:
    """A claim of one or more parts (bools): "yes" if every part holds, "partly" if some do, else "no"."""
    parts = [bool(x) for x in (parts if isinstance(parts, (list, tuple)) else [parts])]
    return "yes" if all(parts) else "partly" if any(parts) else "no"


def overshoot_note(per: dict, output: str) -> str:
    """Why the PSSC's largest overshoot of ``output`` in one scenario's runs ``per`` is there, from the runs: the
    step, the output's offset from the old target over the 5 cycles before it, the old target's admissible
    reference, the same PSSC without preview (``run_all``'s extra run). Empty below :data:`NO_OVERSHOOT_PCT`."""
    p = per["PSSC"]
    po = p["outputs"][output]["max_overshoot_pct"]
    equal = EQUAL if abs(po - per["DSMC"]["outputs"][output]["max_overshoot_pct"]) < 0.5 else ""
    if po < NO_OVERSHOOT_PCT:
        return equal
    unit = "CAD" if output == "CA50" else "kPa"
    st = max(p["outputs"][output]["steps"], key=lambda x: x["overshoot_pct"])
    c, old, new = st["cycle"], st["from"], st["to"]
    sign = 1.0 if new > old else -1.0
    reached = new + sign * st["overshoot_pct"] / 100.0 * abs(new - old)
    parts = [f"PSSC {po:.1f} % at the step of cycle {c} ({old:g} -> {new:g} {unit}): {output} reached {reached:.2f}"]
    before = next((x for x in p["outputs"][output]["segments"] if x["end_cycle"] == c - 1), None)
    offset = 0.0                                 # the first segment's step starts from the first measurement
    if before is not None:
        offset = float(_window(p["csv"], output, max(before["cycle"], c - 5), c - 1).mean()) - old
        parts[0] += f", from {offset:+.2f} {unit} off the old target over the 5 cycles before"
        adm = before.get("adm_end")
        if adm is not None and abs(adm - old) > (0.01 if output == "CA50" else 0.1):
            parts.append(f"the old target was beyond the plant ({output}_adm {adm:.2f} {unit}, its steady-state map)")
    q = per.get("_" + UNPREVIEWED)
    if q is not None:
        p0 = next((x["overshoot_pct"] for x in q["outputs"][output]["steps"] if x["cycle"] == c), 0.0)
        parts.append(f"the PSSC without preview {p0:.1f} % there")
        if p0 < NO_OVERSHOOT_PCT and offset * sign > 0:
            parts.append("so preview adds it: Eq. 7 as printed (H(k) = y_d(k)), the PSSC's optimum where nothing "
                         "binds, keeps e(k+1) = -beta e(k) across the step and carries the loop's steady offset at the "
                         "old target (the paper's laws have no offset-free filter) beyond the new target; without "
                         "preview the error is taken against the new target")
    return "; ".join(parts + ([equal] if equal else []))


def claims(results: dict) -> List[dict]:
    """The paper's claims with our numbers: rows of figure, quantity, PSSC, DSMC, PSSC+ (None if not run),
    paper (with the threshold each is checked against), holds (every part of the claim), verdict (:func:`verdict`),
    note."""
    rows: List[dict] = []

    def add(fig, quantity, pssc, dsmc, paper, holds, note="", plus=None):
        v = verdict(holds)
        rows.append(dict(figure=fig, quantity=quantity, PSSC=pssc, DSMC=dsmc, PSSCplus=plus, paper=paper,
                         holds=v == "yes", verdict=v, note=note))

    def plus_of(fig, key=None):
        m = results[fig].get(PLUS)
        return None if m is None else (m if key is None else key(m))

    def no_overshoot(fig, output, when=""):
        po, do = (results[fig][c]["outputs"][output]["max_overshoot_pct"] for c in ("PSSC", "DSMC"))
        add(fig[3:], f"max overshoot of {output} [% of step]", po, do,
            f"PSSC none (< {NO_OVERSHOOT_PCT:g} % of the step), DSMC overshoots (>= {NO_OVERSHOOT_PCT:g} %{when})",
            [po < NO_OVERSHOOT_PCT, do >= NO_OVERSHOOT_PCT], overshoot_note(results[fig], output),
            plus_of(fig, lambda m: m["outputs"][output]["max_overshoot_pct"]))

    if "fig2" in results:
        for o in ("CA50", "IMEP"):
            no_overshoot("fig2", o, "; the paper: in the first 10 cycles")
    if "fig3" in results:
        p, d = results["fig3"]["PSSC"], results["fig3"]["DSMC"]
        q = results["fig3"].get(PLUS)
        low = _low_imep_segments(d)
        reach = [float(_window(d["csv"], "IMEP", s["end_cycle"] - 4, s["end_cycle"]).mean()) for s in low]
        add("3", "DSMC cycles with FQ at FQ_min", p["saturated_cycles"]["FQ"], d["saturated_cycles"]["FQ"],
            "DSMC saturates FQ (>= 10 cycles)", d["saturated_cycles"]["FQ"] >= 10,
            plus=plus_of("fig3", lambda m: m["saturated_cycles"]["FQ"]))
        add("3", "IMEP steady-state error in the unreachable segments [kPa]",
            [round(s["ss_error"], 1) for s in _low_imep_segments(p)], [round(s["ss_error"], 1) for s in low],
            "DSMC keeps an IMEP error (> 10 kPa in each)", all(abs(s["ss_error"]) > 10 for s in low),
            plus=None if q is None else [round(s["ss_error"], 1) for s in _low_imep_segments(q)])
        adm = [s["adm_end"] for s in _low_imep_segments(p)]
        add("3", "PSSC IMEP_adm at segment end vs lowest reachable IMEP (FQ = FQ_min) [kPa]",
            [round(a, 1) for a in adm], [round(r, 1) for r in reach],
            "IMEP_adm = lowest reachable IMEP (within 15 kPa)",
            all(abs(a - r) < 15.0 for a, r in zip(adm, reach)),
            plus=None if q is None else [round(s["adm_end"], 1) for s in _low_imep_segments(q)])
        follow = [s["ss_error_adm"] for s in _low_imep_segments(p)]
        add("3", "PSSC IMEP - IMEP_adm at segment end [kPa]", [round(f, 1) for f in follow], None,
            "IMEP follows IMEP_adm (within 10 kPa)", all(abs(f) < 10.0 for f in follow),
            plus=None if q is None else [round(s["ss_error_adm"], 1) for s in _low_imep_segments(q)])
        for o in ("CA50", "IMEP"):           # "overshoot-free performance for both desired trajectories"
            no_overshoot("fig3", o)
    if "fig4a" in results:
        p, d = results["fig4a"]["PSSC"], results["fig4a"]["DSMC"]
        pm, dm = p["outputs"]["CA50"]["mae"], d["outputs"]["CA50"]["mae"]
        add("4a", "mean |CA50 error| [CAD]", pm, dm, "PSSC 0.5, DSMC 2 (PSSC < DSMC)", pm < dm,
            EQUAL if abs(pm - dm) < 0.01 else "", plus_of("fig4a", lambda m: m["outputs"]["CA50"]["mae"]))
    if "fig4b" in results:
        p, d = results["fig4b"]["PSSC"], results["fig4b"]["DSMC"]
        pw = _window(p["csv"], "IMEP", 41, 60)
        dw = _window(d["csv"], "IMEP", 41, 60)
        qw = plus_of("fig4b", lambda m: _window(m["csv"], "IMEP", 41, 60))
        pe, de = float(np.mean(np.abs(pw - 600.0))), float(np.mean(np.abs(dw - 600.0)))
        add("4b", "mean |IMEP - 600| over cycles 41-60 [kPa]", pe, de,
            "DSMC loses IMEP (> 10 kPa), PSSC holds 600 (closer than the DSMC)", [de > 10.0, pe < de],
            f"our plant's IMEP hardly depends on SOI: the DSMC moves SOI by "
            f"{float(np.ptp(_window(d['csv'], 'SOI', 40, 60))):.1f} CAD over cycles 40-60 and IMEP stays within "
            f"{de:.2g} kPa of 600 on average: the CA50 drop does not disturb IMEP"
            if de < 10.0 else "", None if qw is None else float(np.mean(np.abs(qw - 600.0))))
        add("4b", "min IMEP over cycles 41-60 [kPa]", float(pw.min()), float(dw.min()),
            "DSMC drops (to <= 590 kPa), PSSC ~600 (> 590 kPa)", [dw.min() <= 590.0, pw.min() > 590.0],
            "" if dw.min() <= 590.0 else "the DSMC does not drop: our plant's IMEP hardly depends on SOI",
            None if qw is None else float(qw.min()))
    rows += plus_claims(results)
    for fig in ("fig5a", "fig5b"):
        if fig in results:
            p, d = results[fig]["PSSC"], results[fig]["DSMC"]
            noise = variability_notes(p, results[fig].get("_ideal"))
            add(fig[3:], "mean |IMEP error| [kPa]", p["outputs"]["IMEP"]["mae"], d["outputs"]["IMEP"]["mae"],
                "PSSC 11.4 (within 1.5x)" if fig == "fig5b" else "-",
                fig != "fig5b" or p["outputs"]["IMEP"]["mae"] <= 11.4 * 1.5, noise["IMEP"],
                plus_of(fig, lambda m: m["outputs"]["IMEP"]["mae"]))
            add(fig[3:], "mean |CA50 error| [CAD]", p["outputs"]["CA50"]["mae"], d["outputs"]["CA50"]["mae"],
                "PSSC 0.4 (within 1.5x)" if fig == "fig5b" else "-",
                fig != "fig5b" or p["outputs"]["CA50"]["mae"] <= 0.4 * 1.5, noise["CA50"],
                plus_of(fig, lambda m: m["outputs"]["CA50"]["mae"]))
    return rows


def variability_notes(m: dict, ideal: Optional[dict] = None) -> Dict[str, str]:
    """Per output, why a per-cycle feedback keeps a mean error under cyclic variability: the plant's
    ``cv_*`` and ``noise_*`` of the run ``m`` (its metadata) and, given, the ideal open loop's mean |error|
    (:func:`ideal_open_loop`)."""
    plant = met.load_meta(m["csv"]).get("parameters", {}).get("plant", {})
    notes = {}
    for output, unit in (("CA50", "CAD"), ("IMEP", "kPa")):
        cv, noise = plant.get(f"cv_{output}"), plant.get(f"noise_{output}")
        if cv is None and noise is None:
            notes[output] = ""
            continue
        ol = f": the ideal open loop's mean |error| is {ideal[output]['mae']:.3g} {unit}" if ideal else ""
        notes[output] = (f"our {output} varies by {float(cv or 0):g} {unit} from cycle to cycle at constant inputs "
                         f"plus {float(noise or 0):g} {unit} sensor noise{ol}; a per-cycle feedback cannot predict "
                         "white variability")
    return notes


def first_input_move(csv, step_cycle: int, tol: float = 1e-3) -> int:
    """When the inputs start moving for the target step of ``step_cycle``: the earliest cycle c such that
    SOI or FQ changes by more than ``tol`` from each cycle to the next on c-1 .. step_cycle-1
    (``step_cycle`` itself: the inputs first move in the step's own cycle, no anticipation)."""
    data = read_results(csv)
    cyc = np.asarray(data["cycle"], int).tolist()
    u = np.column_stack([np.asarray(data["SOI"], float), np.asarray(data["FQ"], float)])
    move = {c: float(np.max(np.abs(u[i] - u[i - 1]))) > tol for i, c in enumerate(cyc) if i > 0}
    c = step_cycle
    while c - 1 in move and move[c - 1] and c > step_cycle - 10:
        c -= 1
    return c


def share_before_step(csv, step_cycle: int, first: int, end_cycle: int) -> float:
    """How much of its input change a run makes before a target step: the largest, over SOI and FQ, of
    |u(step_cycle - 1) - u(first - 1)| / |u(end_cycle) - u(first - 1)| (0 if it does not anticipate;
    ``first`` from :func:`first_input_move`, ``end_cycle`` the last cycle of the step's segment)."""
    if first >= step_cycle:
        return 0.0
    data = read_results(csv)
    row = {c: i for i, c in enumerate(np.asarray(data["cycle"], int).tolist())}
    share = 0.0
    for u in ("SOI", "FQ"):
        v = np.asarray(data[u], float)
        total = v[row[end_cycle]] - v[row[first - 1]]
        if abs(total) > 1e-9:
            share = max(share, abs(v[row[step_cycle - 1]] - v[row[first - 1]]) / abs(total))
    return float(share)


def reachable_segments(m: dict) -> List[dict]:
    """Segments (of both outputs at once) of run ``m`` with the mean error over their last 5 cycles (the
    steady state the PSSC+ claims measure); ``reachable``: the run's admissible reference equals the target
    there (within 0.01 CAD, 0.1 kPa) and no input is at a bound."""
    data = read_results(m["csv"])
    b = met.load_meta(m["csv"]).get("bounds", {})
    ref = {o: np.asarray(data[f"{o}_ref"], float) for o in ("CA50", "IMEP")}
    change = np.flatnonzero((np.diff(ref["CA50"]) != 0) | (np.diff(ref["IMEP"]) != 0)) + 1
    edges = [0, *change.tolist(), len(ref["CA50"])]
    out = []
    for a, e in zip(edges[:-1], edges[1:]):
        tail = slice(e - 5, e)
        at_bound = False
        for u in ("SOI", "FQ"):
            v = np.asarray(data[u], float)[tail]
            lo, hi = b.get(f"{u}_min"), b.get(f"{u}_max")
            at_bound |= bool((lo is not None and np.any(v <= lo + 1e-6)) or (hi is not None and np.any(v >= hi - 1e-6)))
        errs = {o: float(np.mean(np.asarray(data[o], float)[tail] - ref[o][tail])) for o in ("CA50", "IMEP")}
        names = data.dtype.names
        off = [float(np.max(np.abs(np.asarray(data[f"{o}_adm"], float)[tail] - ref[o][tail]))) > tol
               for o, tol in (("CA50", 0.01), ("IMEP", 0.1)) if f"{o}_adm" in names]
        out.append({"cycle": a + 1, "end_cycle": e, "reachable": not at_bound and not any(off), **errs})
    return out


def plus_claims(results: dict) -> List[dict]:
    """The PSSC+'s measurements beyond the paper (against the DSMC with preview, steady state, anticipation,
    fig5 against the ideal open loop), as claim rows (each with ``verdict`` as in :func:`claims`)."""
    rows: List[dict] = []
    figs = [f for f in ("fig2", "fig4a") if f in results and PLUS in results[f]]
    for fig in figs:
        p, d, q = results[fig]["PSSC"], results[fig]["DSMC"], results[fig][PLUS]
        e = {o: (p["outputs"][o]["mae"], d["outputs"][o]["mae"], q["outputs"][o]["mae"]) for o in ("CA50", "IMEP")}
        gain = max(1.0 - e[o][2] / e[o][1] for o in e)
        ok = all(e[o][2] <= e[o][1] for o in e) and gain >= 0.10
        for o in ("CA50", "IMEP"):
            rows.append(dict(figure=fig[3:], quantity=f"mean |{o} error| [{'CAD' if o == 'CA50' else 'kPa'}], "
                             "all with preview", PSSC=e[o][0], DSMC=e[o][1], PSSCplus=e[o][2],
                             paper="PSSC+ <= DSMC, >= 10 % smaller on one", holds=ok,
                             note=f"PSSC+ {100 * (1 - e[o][2] / e[o][1]):.0f} % below the DSMC with preview"))
        over = {o: (p["outputs"][o]["max_overshoot_pct"], d["outputs"][o]["max_overshoot_pct"],
                    q["outputs"][o]["max_overshoot_pct"]) for o in ("CA50", "IMEP")}
        rows.append(dict(figure=fig[3:], quantity="max overshoot CA50 / IMEP [%]", PSSC=[*over["CA50"][:1], *over["IMEP"][:1]],
                         DSMC=[over["CA50"][1], over["IMEP"][1]], PSSCplus=[over["CA50"][2], over["IMEP"][2]],
                         paper="PSSC+ no larger than the DSMC", holds=all(over[o][2] <= over[o][1] + 1e-9 for o in over),
                         note="" if all(over[o][2] <= over[o][1] + 1e-9 for o in over) else
                         "overshoot counts only excursions beyond the target: the PSSC+ has no steady offset, so its "
                         "coupling transient at an IMEP step (what the design model, with its steady-state map, "
                         "misses at the new load) counts in full, the DSMC's starts from its offset"))
    for fig in ("fig2", "fig4a", "fig4b"):
        if fig in results and PLUS in results[fig]:
            segs = reachable_segments(results[fig][PLUS])
            reach = [s for s in segs if s["reachable"]]
            worst = (max(abs(s["CA50"]) for s in reach), max(abs(s["IMEP"]) for s in reach)) if reach else (0.0, 0.0)
            rows.append(dict(figure=fig[3:], quantity="PSSC+ steady-state error, reachable segments "
                             "(max |mean of last 5 cycles|) CA50 [CAD] / IMEP [kPa]", PSSC=None, DSMC=None,
                             PSSCplus=[worst[0], worst[1]], paper="< 0.05 CAD, < 1 kPa",
                             holds=worst[0] < 0.05 and worst[1] < 1.0,
                             note=f"{len(reach)} of {len(segs)} segments reachable (admissible reference = "
                                  "target, no input at a bound)"))
            moves = {c: first_input_move(results[fig][c]["csv"], s["cycle"])
                     for c in ("PSSC", "DSMC", PLUS) for s in segs[1:2]}
            if len(segs) > 1:
                step = segs[1]["cycle"]
                share = share_before_step(results[fig][PLUS]["csv"], step, moves[PLUS], segs[1]["end_cycle"])
                rows.append(dict(figure=fig[3:], quantity=f"first input move before the step at cycle "
                                 f"{step} (cycle)", PSSC=moves["PSSC"], DSMC=moves["DSMC"],
                                 PSSCplus=moves[PLUS], paper="PSSC reacts to upcoming changes faster",
                                 holds=moves[PLUS] < step,
                                 note="PSSC, DSMC: a relative-degree-one loop follows a reachable step in the cycle "
                                      "it happens (Eq. 7 with preview), moving earlier pays only where the box binds; "
                                      f"PSSC+: its input-move cost spreads the step, {100 * share:.1f} % of its "
                                      "input change comes before the step"))
    for fig in ("fig5a", "fig5b"):
        ideal = results.get(fig, {}).get("_ideal")
        if ideal is None:
            continue
        r = {c: [results[fig][c]["outputs"][o]["mae"] / ideal[o]["mae"] for o in ("CA50", "IMEP")]
             for c in ("PSSC", "DSMC", PLUS)}
        rows.append(dict(figure=fig[3:], quantity="mean |error| / ideal open loop's, CA50 / IMEP", PSSC=r["PSSC"],
                         DSMC=r["DSMC"], PSSCplus=r[PLUS], paper="PSSC+ <= 1.1", holds=max(r[PLUS]) <= 1.1,
                         note=f"ideal open loop: {ideal['CA50']['mae']:.3g} CAD, {ideal['IMEP']['mae']:.3g} kPa "
                              "(steady inputs of each target, same seed)"))
    for r in rows:
        r["verdict"] = verdict(r["holds"])
    return rows


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.3g}"
    if isinstance(v, list):
        return ", ".join(_fmt(x) for x in v)
    return str(v)


def _verdict_cell(v: str) -> str:
    return v if v == "yes" else f"**{v}**"


def summary_markdown(results: dict, rows: List[dict], header: str = "") -> str:
    lines = ["# rcci-cosim paper: our runs beside the paper's claims", ""]
    if header:
        lines += [header, ""]
    lines += ["## Claims", "", "PSSC and DSMC: the paper's laws, both with the reference preview (Eq. 7's H(k+1); "
              "Eq. 20 along the previewed targets). PSSC+: beyond the paper (preview, tracking and input-move "
              "cost, offset-free filter, steady-state map; docs: Our FMUs, \"The PSSC+ preset\"). " + EQUAL + ". Each "
              f"claim is checked against the threshold its paper column states (no overshoot: below {NO_OVERSHOOT_PCT:g} "
              "% of the step, for every such claim); partly: some of its parts hold, the note says which and why.", "",
              "| Fig. | quantity | PSSC | DSMC | PSSC+ | paper | holds | note |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['figure']} | {r['quantity']} | {_fmt(r['PSSC'])} | {_fmt(r['DSMC'])} | "
                     f"{_fmt(r.get('PSSCplus'))} | {r['paper']} | {_verdict_cell(r['verdict'])} | {r['note']} |")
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
    lines += ["", "Overshoot: largest excursion beyond the new target in % of the step (cosim/loop/metrics.py); "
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
