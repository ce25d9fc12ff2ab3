"""The parent's side: batches of sequences in child processes, findings saved for replay, and replay."""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Optional, Sequence

from cosim.fmi.fmu_io import sha256
from cosim.runtime.supervisor import TIMEOUT, Child, signal_name
from cosim.tools.fuzz.generate import CLASSES, generate
from cosim.tools.fuzz.machine import STATUS, Target, _is_number, read_fmi2
from cosim.tools.fuzz.report import ClassStats, Finding, FuzzReport, _fmi_name, _show, write_summary


def _child(fmu: Path, log_path: Path) -> Child:
    """A child process that runs sequences on ``fmu`` (:mod:`cosim.tools.fuzz.executor`); its output goes to
    ``log_path``."""
    return Child("cosim.tools.fuzz", ["--worker", str(fmu)], stderr=log_path)


def _ended(child: Child) -> Optional[int]:
    """The exit status of a child whose output ended, once it is gone."""
    code = child.wait(10.0)
    child.close()
    return code


def _kill(child: Child) -> None:
    child.kill()
    child.close()


def _death(code: Optional[int]) -> str:
    if code is None:
        return "died"
    if code < 0:
        return f"killed by {signal_name(code)}"
    return f"exited with status {code}"


def run_sequence(child: Child, calls, timeout: float, on_report=None):
    """Run one sequence in ``child``; returns (outcome, last call report, reports).

    outcome: "done", "crash" (the child died) or "hang" (a call took longer than ``timeout``).
    """
    child.send({"calls": calls})
    reports, current = [], None
    while True:
        msg = child.read(timeout if timeout > 0 else None)
        if msg == TIMEOUT:
            return "hang", current, reports
        if msg is None:
            return "crash", current, reports
        if msg.get("done"):
            return "done", current, reports
        if "call" in msg:
            current = msg
        reports.append(msg)
        if on_report is not None:
            on_report(msg)


def load_cycle(path: Path, cmap=None) -> Optional[float]:
    """One engine cycle [s] = 120 / N_e for an FMU with an engine-speed parameter (through the map)."""
    md = read_fmi2(path)
    names = {v.name: v for v in md.modelVariables}
    for role in ("plant", "controller"):
        link = (cmap or {}).get(role, {}).get("N_e")
        name = link.name if link is not None else "N_e"
        v = names.get(name)
        if v is not None and _is_number(v.start) and float(v.start) > 0:
            n_e = link.to_contract(float(v.start)) if link is not None else float(v.start)
            return 120.0 / n_e if n_e > 0 else None
    return None


def fuzz(fmu, *, sequences: int = 2000, seed: int = 0, timeout: float = 30.0, out_dir="results/fuzz",
         cmap=None, classes: Sequence[str] = CLASSES, progress=None) -> FuzzReport:
    """Run ``sequences`` sequences (round robin over ``classes``) against ``fmu``; see the module doc.

    ``<out_dir>/fuzz.json`` is rewritten every 20 sequences and at the end; a
    KeyboardInterrupt stops the run between sequences and returns what ran
    (``report.interrupted``). ``progress``: a :class:`cosim.loop.progress.Progress` of the sequences.
    """
    fmu = Path(fmu)
    target = Target(read_fmi2(fmu), load_cycle(fmu, cmap))
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    sha = sha256(fmu)
    report = FuzzReport(fmu=fmu, seed=seed, sequences=sequences, stats={c: ClassStats() for c in classes})
    started = time.perf_counter()
    log_path = out_dir / f"{fmu.stem}-worker.log"
    log_path.write_bytes(b"")
    child = None
    try:
        for index in range(sequences):
            cls = classes[index % len(classes)]
            calls = generate(target, cls, seed, index)
            if child is None:
                child = _child(fmu, log_path)
                report.children += 1
            outcome, current, reports = run_sequence(child, calls, timeout)
            st = report.stats[cls]
            st.sequences += 1
            for r in reports:
                if "status" in r:
                    st.calls += 1
                    st.slowest = max(st.slowest, r.get("s", 0.0))
                    if not r["legal"]:
                        st.illegal += 1
                        st.illegal_error += r["status"] >= 3
                        if r["status"] == 0:
                            st.illegal_ok += 1
                            st.illegal_ok_logged += bool(r.get("logged_error"))
                            call = calls[r["i"]] if 0 <= r["i"] < len(calls) else ["?"]
                            if not r.get("logged_error"):
                                report.illegal_ok_examples.setdefault(cls, _show(call, _state_of(reports, r["i"])))
                if r.get("nonfinite"):
                    st.nonfinite += 1
                    report.findings.append(Finding("nonfinite", cls, index, r["i"], calls[r["i"]],
                                                   "non-finite " + ", ".join(r["nonfinite"]) +
                                                   " after legal calls answered OK"))
                    break
            if outcome != "done":
                call = current["call"] if current else ["start"]
                if outcome == "crash":
                    st.crashes += 1
                    detail = f"the host {_death(_ended(child))} in {_show(call)}"
                else:
                    st.hangs += 1
                    _kill(child)
                    detail = f"{_fmi_name(call)} did not return within {timeout:g} s: {_show(call)}"
                child = None
                report.findings.append(Finding(outcome, cls, index, current["i"] if current else -1, call, detail))
            for f in report.findings:
                if f.index == index and f.file is None:
                    f.file = _save(out_dir, fmu, sha, seed, f, calls)
            report.done = index + 1
            if progress is not None:
                progress.update(index + 1)
            if report.done % 20 == 0:
                report.seconds = time.perf_counter() - started
                write_summary(report, out_dir / "fuzz.json")
    except KeyboardInterrupt:
        report.interrupted = True
        # Ctrl-C may land between counting a sequence in its class and in ``done``: the sequences that
        # ran are the ones counted per class, so the summary's counts always add up
        report.done = sum(st.sequences for st in report.stats.values())
        if child is not None:
            _kill(child)
            child = None
    finally:
        if child is not None:
            child.close()
    report.seconds = time.perf_counter() - started
    write_summary(report, out_dir / "fuzz.json")
    return report


def _state_of(reports, i) -> str:
    for r in reports:
        if r.get("i") == i and "state" in r:
            return r["state"]
    return "?"


def _save(out_dir: Path, fmu: Path, sha: str, seed: int, f: Finding, calls) -> Path:
    path = out_dir / f"{fmu.stem}-{f.cls}-{seed}-{f.index}.json"
    path.write_text(json.dumps({
        "format": "rcci-cosim-fuzz-sequence/1", "fmu": str(fmu), "sha256": sha, "seed": seed, "class": f.cls,
        "index": f.index, "finding": {"kind": f.kind, "call_index": f.call_index, "call": f.call,
                                      "detail": f.detail},
        "calls": calls}, indent=1) + "\n")
    return path


def replay(fmu, sequence_file, timeout: float = 30.0, stream=None, log_path=None) -> str:
    """Run one saved sequence alone in a fresh child, printing every call.

    Returns the outcome: "done", "crash", "hang" or "nonfinite". The child's own
    output goes to ``log_path`` (default: beside the sequence file).
    """
    stream = stream or sys.stdout
    try:
        data = json.loads(Path(sequence_file).read_text())
        calls = data["calls"]
        if not isinstance(calls, list):
            raise TypeError
    except (ValueError, KeyError, TypeError):  # JSONDecodeError and UnicodeDecodeError are ValueErrors
        raise ValueError(f"{sequence_file}: not a saved fuzz sequence (a JSON file with \"calls\", "
                         "as <out>/<FMU>-<class>-<seed>-<index>.json)") from None
    fmu = Path(fmu)
    log_path = Path(log_path) if log_path else Path(sequence_file).with_suffix(".worker.log")
    child = _child(fmu, log_path)

    def show(msg):
        if "call" in msg:
            tag = "" if msg.get("legal", True) else "  [illegal]"
            stream.write(f"{msg['i']:4d} {_show(msg['call'], msg.get('state', ''))}{tag}"
                         + (f"  skipped: {msg['skipped']}" if "skipped" in msg else "") + "\n")
        elif "status" in msg:
            stream.write(f"       -> {STATUS[msg['status']] if 0 <= msg['status'] < 6 else msg['status']}"
                         f" ({msg['s'] * 1e3:.1f} ms)" + (f"  NON-FINITE {', '.join(msg['nonfinite'])}"
                                                         if msg.get("nonfinite") else "") + "\n")
            for line in msg.get("log", []):
                stream.write(f"          {line}\n")
        stream.flush()

    outcome, current, reports = run_sequence(child, calls, timeout, on_report=show)
    if outcome == "crash":
        stream.write(f"CRASH: the host {_death(_ended(child))} in {_fmi_name(current['call'])}\n")
    elif outcome == "hang":
        _kill(child)
        stream.write(f"HANG: {_fmi_name(current['call'])} did not return within {timeout:g} s\n")
    else:
        child.close()
        if any(r.get("nonfinite") for r in reports):
            outcome = "nonfinite"
    stream.write(f"outcome: {outcome} (recorded: {data.get('finding', {}).get('kind', '?')})"
                 + (f"; the child's output is in {log_path}" if outcome in ("crash", "hang") else "") + "\n")
    return outcome
