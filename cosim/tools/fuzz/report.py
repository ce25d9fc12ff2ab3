"""What a fuzz run found: per-class counts, findings, the text report and ``fuzz.json``."""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional


@dataclass
class ClassStats:
    sequences: int = 0
    calls: int = 0
    crashes: int = 0
    hangs: int = 0
    nonfinite: int = 0
    illegal: int = 0
    illegal_ok: int = 0
    illegal_ok_logged: int = 0  # of those, the FMU logged an error (pythonfmu FMUs cannot return one)
    illegal_error: int = 0  # illegal calls answered fmi2Error or fmi2Fatal (the standard's answer)
    slowest: float = 0.0  # [s] the longest call that returned


@dataclass
class Finding:
    kind: str  # "crash", "hang", "nonfinite"
    cls: str
    index: int
    call_index: int
    call: list
    detail: str
    file: Optional[Path] = None


@dataclass
class FuzzReport:
    fmu: Path
    seed: int
    sequences: int
    stats: Dict[str, ClassStats] = field(default_factory=dict)
    findings: List[Finding] = field(default_factory=list)
    illegal_ok_examples: Dict[str, str] = field(default_factory=dict)
    children: int = 0
    seconds: float = 0.0
    done: int = 0  # sequences run (fewer than ``sequences`` if interrupted)
    interrupted: bool = False

    @property
    def failed(self) -> bool:
        return bool(self.findings)



def _fmi_name(call) -> str:
    op = call[0]
    names = {"setup": "fmi2SetupExperiment", "enter": "fmi2EnterInitializationMode",
             "exit": "fmi2ExitInitializationMode", "step": "fmi2DoStep", "terminate": "fmi2Terminate",
             "reset": "fmi2Reset", "free": "fmi2FreeInstance", "getstate": "fmi2GetFMUstate",
             "setstate": "fmi2SetFMUstate", "freestate": "fmi2FreeFMUstate", "serialize": "fmi2SerializeFMUstate",
             "deserialize": "fmi2DeSerializeFMUstate", "instantiate": "fmi2Instantiate", "start": "start-up"}
    if op in ("set", "get"):
        return f"fmi2{op.capitalize()}{call[1]}"
    return names.get(op, op)


def _show(call, state: str = "") -> str:
    args = ", ".join(_short(a) for a in call[2 if call[0] in ("set", "get") else 1:])
    return f"{_fmi_name(call)}({args})" + (f" in state {state}" if state else "")


def _short(a) -> str:
    s = json.dumps(a) if not isinstance(a, float) else repr(a)
    return s if len(s) <= 40 else s[:37] + "..."



def format_report(r: FuzzReport) -> str:
    ran = f"{r.done} of {r.sequences} sequences (interrupted)" if r.interrupted else f"{r.done} sequences"
    lines = [f"fuzz {r.fmu.name}: {ran}, seed {r.seed}, {r.seconds:.0f} s, {r.children} child process(es)",
             f"  {'class':<10} {'sequences':>9} {'calls':>7} {'crashes':>7} {'hangs':>5} {'non-finite':>10} "
             f"{'illegal':>7} {'illegal->OK':>11} {'(error logged)':>14} {'illegal->Error':>14} {'slowest':>8}"]
    for cls, s in r.stats.items():
        lines.append(f"  {cls:<10} {s.sequences:>9} {s.calls:>7} {s.crashes:>7} {s.hangs:>5} {s.nonfinite:>10} "
                     f"{s.illegal:>7} {s.illegal_ok:>11} {s.illegal_ok_logged:>14} {s.illegal_error:>14} "
                     f"{s.slowest:>7.2f}s")
    for cls, example in r.illegal_ok_examples.items():
        lines.append(f"  illegal call answered OK, no error logged ({cls}), e.g. {example}")
    for f in r.findings:
        lines.append(f"  FINDING {f.kind} [{f.cls} #{f.index}, call {f.call_index}]: {f.detail}; "
                     f"replay: rcci-cosim fuzz {r.fmu} --replay {f.file}")
    lines.append("result: " + (f"{len(r.findings)} finding(s)" if r.findings else
                               "no crash, no hang, no non-finite output after legal calls"))
    return "\n".join(lines)


def write_summary(r: FuzzReport, path: Path) -> Path:
    path.write_text(json.dumps({
        "fmu": str(r.fmu), "seed": r.seed, "sequences": r.sequences, "done": r.done,
        "interrupted": r.interrupted, "seconds": round(r.seconds, 1),
        "children": r.children, "classes": {c: vars(s) for c, s in r.stats.items()},
        "illegal_ok_examples": r.illegal_ok_examples,
        "findings": [{"kind": f.kind, "class": f.cls, "index": f.index, "call_index": f.call_index,
                      "call": f.call, "detail": f.detail, "file": str(f.file)} for f in r.findings],
    }, indent=1) + "\n")
    return path
