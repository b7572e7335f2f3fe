"""Persistence windows over per-step verdicts, and metrics of diagnosis over time (§5.2).

A diagnosis runs at every step of B trajectories of T steps: `detected [B, T]` (some test
rejects at step t) and `suspects [B, T, C]` (candidate c explains step t). A *rule* turns
a flag sequence into the steps at which it fires, trading time to detect against alarms
on transients ("isolate to a component in 3 out of 5 consecutive steps", Rossi 2012 §5.2):

    PerStep()        fires at t when the flag at t is set              ("per-step")
    MofN(3, 5)       fires at t when >= 3 of the flags t-4 … t are set  ("3-of-5")
    Consecutive(3)   fires at t when the flags t-2 … t are all set      ("3-consecutive")

Time is the last axis of `apply`; steps before 0 count as unset, so MofN(m, n) cannot
fire before step m-1. `windowed` applies a detection and an isolation rule to a series
and takes the reconfiguration decision: the candidates firing at the first isolating step.

Conventions. A step index of -1 means "never" (first steps) or "no fault" (onsets).
An alarm *onset* is a fault-free step that fires while the step before did not (or step
0 firing). `missed_within` counts a fault as found when the rule fires at some step in
[onset, onset + deadline], both ends inclusive; firing before the onset does not count.
Intervals are [lo, hi] at confidence `level`; with no data, values and intervals are NaN.
"""

from ._metrics import correct_isolation as correct_isolation
from ._metrics import false_alarm_rate as false_alarm_rate
from ._metrics import missed_within as missed_within
from ._metrics import poisson_interval as poisson_interval
from ._metrics import proportion_interval as proportion_interval
from ._metrics import time_to as time_to
from ._rules import Consecutive as Consecutive
from ._rules import MofN as MofN
from ._rules import PerStep as PerStep
from ._rules import Rule as Rule
from ._rules import first_step as first_step
from ._rules import rule as rule
from ._series import SeriesVerdict as SeriesVerdict
from ._series import nominal_steps as nominal_steps
from ._series import windowed as windowed

__all__ = [
    "Consecutive",
    "MofN",
    "PerStep",
    "Rule",
    "SeriesVerdict",
    "correct_isolation",
    "false_alarm_rate",
    "first_step",
    "missed_within",
    "nominal_steps",
    "poisson_interval",
    "proportion_interval",
    "rule",
    "time_to",
    "windowed",
]
