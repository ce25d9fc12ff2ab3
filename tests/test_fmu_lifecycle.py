"""Many instances of each of our FMUs in one host process, with good and bad input.

Regression guard for two pythonfmu 0.7 defects that corrupt the host's heap
and crash it later (typically at interpreter exit): a Python exception that
reaches pythonfmu (our FMUs never raise; see fmu_common.slave), a slave
class whose body defines no method (see fmu_controller/pssc_fmu.py). The
host runs in a subprocess so a crash shows as its exit code; it leaves through
cosim.fmi.fmu_io.exit_process, which skips pythonfmu's faulty exit-time finalizer.
"""
from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

BAD_PARAMETER = {"RCCIEngine": {"N_e": 0.0}, "PSSC": {"beta_CA50": 2.0}, "DSMC": {"FQ_min": 99.0}}
BAD_INPUT = {"RCCIEngine": "SOI", "PSSC": "CA50", "DSMC": "IMEP_ref"}


@pytest.mark.parametrize("name", ["RCCIEngine", "PSSC", "DSMC"])
def test_many_instances_with_bad_input_leave_the_host_healthy(built, name):
    script = textwrap.dedent(f"""
        from cosim.fmi.fmu_io import FMUInstance, FMUError, exit_process
        path, bad_parameter, bad_input = {str(built(name))!r}, {BAD_PARAMETER[name]!r}, {BAD_INPUT[name]!r}
        for i in range(8):
            with FMUInstance(path) as f:
                f.initialize()
                for k in range(3):
                    f.do_step(k * 0.12, 0.12)
                f.set({{bad_input: float("nan")}})
                try:
                    f.do_step(0.36, 0.12)
                except FMUError:
                    pass
            with FMUInstance(path) as f:
                f.initialize(0.0, bad_parameter)
                try:
                    f.do_step(0.0, 0.12)
                except FMUError:
                    pass
        print("done")
        exit_process(0)  # the documented way out for a host that loaded pythonfmu FMUs
    """)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0 and "done" in done.stdout, (done.returncode, done.stderr[-3000:])


@pytest.mark.parametrize("name, integer_var, real_var", [
    ("RCCIEngine", "cycle", "IMEP"), ("PSSC", "N", "SOI"), ("DSMC", "status", "FQ"),
])
def test_wrong_type_or_unknown_value_references_do_not_corrupt_the_host(built, name, integer_var, real_var):
    """pythonfmu's own typed getters/setters raise on such references; ours log and poison instead."""
    script = textwrap.dedent(f"""
        from cosim.fmi.fmu_io import FMUInstance, FMUError, exit_process
        with FMUInstance({str(built(name))!r}) as f:
            f.initialize()
            raw, vr = f.slave, {{n: v.valueReference for n, v in f.variables.items()}}
            bad = [raw.getReal([vr[{integer_var!r}]]), raw.getInteger([vr[{real_var!r}]]),
                   raw.getReal([99999]), raw.getBoolean([vr[{real_var!r}]])]
            raw.setReal([vr[{integer_var!r}]], [1.0])
            raw.setInteger([99999], [1])
            errors = [t for label, t in f.log if label == "ERROR"]
            assert len(errors) == 6, f.log
            try:
                f.do_step(0.0, 0.12)
                print("stepped")
            except FMUError as exc:
                assert exc.status == 2 and "fmi2SetInteger" in str(exc), exc
                print("discarded")
        print("done")
        exit_process(0)
    """)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0 and "discarded" in done.stdout and "done" in done.stdout, (
        done.returncode, done.stdout, done.stderr[-3000:])
