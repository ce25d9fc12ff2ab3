"""``rcci-cosim fuzz``: seeded random FMI 2.0 call sequences against any co-simulation FMU.

A robustness check of an FMU, ours or a third party's, before a long campaign
or a regression: does it survive what masters do to it?

How it runs
-----------
Sequence ``i`` of a run with seed ``S`` is generated from ``random.Random(
"S/class/i")`` alone, so a seed and an index reproduce it. The classes
(round robin over the sequences):

``lifecycle``
    legal life cycles (instantiate, optional reset and second run, terminate,
    free) with random inputs and parameters, among them NaN, +-inf, huge,
    tiny and subnormal values, out-of-range integers and long strings;
``steps``
    legal life cycles with odd step sizes: fractions of a cycle (down to
    1e-9 cycles), just under and over one cycle, many cycles (up to 100),
    a step too small to change the time; and the illegal ones: zero,
    negative, NaN, inf;
``order``
    a legal life cycle with illegal calls inserted at random places: doStep
    before or during initialization, after terminate or after a discarded
    step; set or get in the wrong state, setup or enter twice, exit without
    enter, terminate twice, a communication point that is not the current
    time; plus reset in the middle (legal);
``refs``
    value references the FMU does not have (the largest + 1, 2^32 - 1,
    random), a value reference of another type (fmi2SetReal on an Integer,
    fmi2GetBoolean on a Real...), Boolean values other than 0 and 1,
    setting outputs and fixed parameters while stepping, empty and repeated
    value-reference lists;
``state``
    fmi2GetFMUstate/fmi2SetFMUstate/fmi2FreeFMUstate, serialization and
    deserialization at odd times (before and during initialization, after a
    discarded step, after terminate and reset, a state from the future or the
    past, a state of an earlier life cycle of the instance), and
    deserialization of bytes that are no state (illegal). Only when the FMU
    declares ``canGetAndSetFMUstate`` (``canSerializeFMUstate``).

The sequences run in a child process (``python -m cosim.tools.fuzz --worker``,
:mod:`cosim.tools.fuzz.executor`, supervised as every worker is:
:class:`cosim.runtime.supervisor.Child`), a batch per child: one child runs
sequences until one crashes it or hangs, and a new child takes the next
sequence. The child reports every call over a pipe before and after making
it, so the parent knows which call crashed or hung.

What counts as a finding (exit status 1)
----------------------------------------
The FMI 2.0 standard, section 4.2.4 ("State Machine of Calling Sequence
from Master to Slave", figure and table of the co-simulation functions
allowed in each state), defines which call is legal when: the states
instantiated, initialization mode, stepComplete, stepFailed (after fmi2Discard
from fmi2DoStep), terminated, error, fatal. The worker follows that machine
(:class:`Machine`), with the conditions of the table on fmi2SetXXX
(instantiated: variables with initial exact or approx; initialization mode:
initial exact or inputs; stepComplete: inputs and tunable parameters only),
section 4.2.2 (fmi2DoStep: communicationStepSize > 0 and
currentCommunicationPoint the FMU's current time, unless a state was just
restored) and the model description (a value reference the FMU has, of the
type of the function).

* **host crash**: the child died (a signal, or an exit) inside an FMI call.
  Legal or not, a call must not take the master down: FMI 2.0 lets an FMU
  answer any problem with fmi2Error or fmi2Fatal (2.1.3), and the
  Modelica Reference FMUs check the state machine in every function.
* **hang**: one call did not return within ``--timeout`` seconds.
* **non-finite output after legal calls**: fmi2GetReal returned NaN or +-inf
  for an output although every call so far was legal, answered fmi2OK or
  fmi2Warning, and the FMU logged no error. The master then has no way to know
  the value is unusable (a NaN input the FMU accepts with OK and passes on
  counts: the FMU should have said fmi2Discard or fmi2Error).

Reported but not findings (exit status 0):

* **illegal calls answered with OK**: the standard leaves the behaviour
  undefined, and a silent OK is the most common answer; we count them per
  class because a master cannot rely on the FMU to catch its mistakes.
  Illegal calls answered with fmi2Error (or fmi2Fatal), the answer of an FMU
  that checks the calling sequence (a native FMU can, a pythonfmu one cannot),
  are counted too (``illegal->Error``).

After an fmi2SetFMUstate the master's state machine is the one the FMU state
was taken in: the FMU restores its calling-sequence state with the rest, as
ours and the Modelica Reference FMUs do.

Never generated, because they are the master's undefined behaviour and no FMU
can defend itself against them: any call after fmi2FreeInstance or after
fmi2Fatal, a null or dangling component or FMU state pointer, a state restored
after fmi2FreeFMUstate, and a state of another FMU.

Replay
------
Every failing sequence is written to ``<out>/<FMU>-<class>-<seed>-<index>.json``
(the calls, the finding, the FMU's SHA-256; numbers in Python's JSON, so NaN
and Infinity appear as such). ``rcci-cosim fuzz FMU --replay FILE`` runs it
alone in a fresh child and prints every call, its status and the FMU's log
lines. A sequence that fails only after others in the same child (state left
behind in the process) replays as passing; the report says so.

Modules: :mod:`~cosim.tools.fuzz.machine` (the state machine), :mod:`~cosim.tools.fuzz.generate`
(the sequences), :mod:`~cosim.tools.fuzz.executor` (the child), :mod:`~cosim.tools.fuzz.session`
(the parent: :func:`fuzz`, :func:`replay`), :mod:`~cosim.tools.fuzz.report`.
"""
from cosim.tools.fuzz.generate import CLASSES, Generator, generate  # noqa: F401
from cosim.tools.fuzz.machine import (ALLOWED, ERROR, FATAL, FREED, INIT, INSTANTIATED, PENDING,  # noqa: F401
                                      STATUS, STEP_COMPLETE, STEP_FAILED, TERMINATED, Machine, Target,
                                      read_fmi2, settable)
from cosim.tools.fuzz.report import ClassStats, Finding, FuzzReport, format_report, write_summary  # noqa: F401
from cosim.tools.fuzz.session import fuzz, load_cycle, replay, run_sequence  # noqa: F401
