"""The fuzz of a native (C) FMU, as the engine and controller tests run it, also under AddressSanitizer + UBSan."""
from __future__ import annotations

import subprocess
from pathlib import Path

from fmpy import extract

from cosim.tools import native_build as nb


def fuzz_native(fmu: Path, sequences: int, out_dir: Path):
    """``sequences`` seeded fuzz sequences: no finding, no illegal call answered with OK, nearly all refused."""
    from cosim.tools.fuzz import format_report, fuzz

    report = fuzz(fmu, sequences=sequences, seed=0, out_dir=out_dir)
    print("\n" + format_report(report))
    assert not report.findings, format_report(report)
    stats = report.stats.values()
    assert sum(s.illegal_ok for s in stats) == 0, "an illegal call was answered with OK"
    assert sum(s.illegal_error for s in stats) > 0.9 * sum(s.illegal for s in stats)
    return report


def sanitized_build(name: str, out_dir: Path) -> Path:
    """The native FMU ``name`` (FMI 2.0, linux) built with -fsanitize=address,undefined (errors abort the host)."""
    fmu = nb.build_native(name, "2", Path(out_dir) / f"{name}.fmu", targets=("linux",), sanitize=True,
                          echo=lambda _: None)
    folder = Path(out_dir) / "unzipped"
    extract(str(fmu), str(folder))
    ldd = subprocess.run(["ldd", str(folder / "binaries" / "linux64" / f"{name}.so")], capture_output=True,
                         text=True).stdout
    assert "libasan" in ldd and "libubsan" in ldd, ldd
    return fmu


def asan_environment(monkeypatch) -> None:
    """The fuzz workers (Python) load the sanitizer runtimes first; Python's own leaks are not ours."""
    libs = [subprocess.run(["gcc", f"-print-file-name={n}"], capture_output=True, text=True).stdout.strip()
            for n in ("libasan.so", "libubsan.so")]
    monkeypatch.setenv("LD_PRELOAD", " ".join(libs))
    monkeypatch.setenv("ASAN_OPTIONS", "detect_leaks=0:abort_on_error=1")
    monkeypatch.setenv("UBSAN_OPTIONS", "halt_on_error=1:print_stacktrace=1")


def sanitizer_reports(log: Path) -> str:
    """The worker log's sanitizer reports ('' if none)."""
    text = Path(log).read_text()
    return text[-3000:] if "AddressSanitizer" in text or "runtime error" in text else ""
