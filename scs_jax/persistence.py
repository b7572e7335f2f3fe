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

from __future__ import annotations

import dataclasses
import math
import re
from typing import NamedTuple

import numpy as np
from scipy import stats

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
    "rule",
    "time_to",
    "windowed",
]

_NAN2 = [math.nan, math.nan]


# ------------------------------------------------------------------------------ rules


def _int(name: str, value, minimum: int = 1) -> int:
    integer = isinstance(value, int | np.integer) and not isinstance(value, bool | np.bool_)
    if not integer or value < minimum:
        raise ValueError(f"{name} must be an int >= {minimum}; got {value!r}")
    return int(value)


def _flags(flags) -> np.ndarray:
    f = np.asarray(flags)
    if f.dtype != np.bool_ or f.ndim < 1:
        raise ValueError(
            f"flags must be a bool array [..., T] with time last; got shape {f.shape} {f.dtype}"
        )
    return f


def _at_least(flags, m: int, n: int) -> np.ndarray:
    """Whether >= m of the flags t-n+1 … t are set, by differences of a cumulative sum."""
    f = _flags(flags)
    s = np.cumsum(f, axis=-1, dtype=np.int64)
    s = np.concatenate([np.zeros(f.shape[:-1] + (n,), np.int64), s], axis=-1)
    return s[..., n:] - s[..., :-n] >= m


@dataclasses.dataclass(frozen=True)
class PerStep:
    """Fires at step t when the flag at t is set."""

    @property
    def name(self) -> str:
        return "per-step"

    @property
    def length(self) -> int:
        return 1

    def apply(self, flags) -> np.ndarray:
        """flags [..., T] bool -> fires [..., T] bool."""
        return _flags(flags).copy()


@dataclasses.dataclass(frozen=True)
class MofN:
    """Fires at step t when at least `m` of the flags t-n+1 … t are set (1 <= m <= n)."""

    m: int
    n: int

    def __post_init__(self):
        object.__setattr__(self, "m", _int("MofN m", self.m))
        object.__setattr__(self, "n", _int("MofN n", self.n))
        if self.m > self.n:
            raise ValueError(
                f"MofN m must be <= n (m of the last n steps); got m={self.m}, n={self.n}: "
                "lower m or widen n"
            )

    @property
    def name(self) -> str:
        return f"{self.m}-of-{self.n}"

    @property
    def length(self) -> int:
        return self.n

    def apply(self, flags) -> np.ndarray:
        """flags [..., T] bool -> fires [..., T] bool."""
        return _at_least(flags, self.m, self.n)


@dataclasses.dataclass(frozen=True)
class Consecutive:
    """Fires at step t when the flags t-k+1 … t are all set (MofN(k, k))."""

    k: int

    def __post_init__(self):
        object.__setattr__(self, "k", _int("Consecutive k", self.k))

    @property
    def name(self) -> str:
        return f"{self.k}-consecutive"

    @property
    def length(self) -> int:
        return self.k

    def apply(self, flags) -> np.ndarray:
        """flags [..., T] bool -> fires [..., T] bool."""
        return _at_least(flags, self.k, self.k)


Rule = PerStep | MofN | Consecutive
"""A persistence rule: `PerStep`, `MofN` or `Consecutive` (what `rule` returns)."""

_M_OF_N = re.compile(r"(\d+)(?:-of-|/)(\d+)")
_CONSECUTIVE = re.compile(r"(\d+)-consecutive")


def rule(spec: Rule | str | None) -> Rule:
    """A rule from a rule, None (PerStep), or "per-step", "3-of-5", "3/5", "3-consecutive"."""
    if isinstance(spec, PerStep | MofN | Consecutive):
        return spec
    if spec is None:
        return PerStep()
    if isinstance(spec, str):
        if spec == "per-step":
            return PerStep()
        if match := _M_OF_N.fullmatch(spec):
            return MofN(int(match[1]), int(match[2]))
        if match := _CONSECUTIVE.fullmatch(spec):
            return Consecutive(int(match[1]))
    raise ValueError(
        f"rule must be a PerStep, MofN or Consecutive, None, or one of 'per-step', "
        f"'M-of-N', 'M/N', 'K-consecutive' (e.g. '3-of-5'); got {spec!r}"
    )


def first_step(flags) -> np.ndarray:
    """flags [..., T] bool -> [...] int64: the first step where set, -1 where never."""
    f = _flags(flags)
    if f.shape[-1] == 0:
        return np.full(f.shape[:-1], -1, np.int64)
    return np.where(f.any(axis=-1), f.argmax(axis=-1), -1).astype(np.int64)


# ------------------------------------------------------------------------------ series


class SeriesVerdict(NamedTuple):
    """Rules applied to a series of B trajectories, T steps, C candidates."""

    alarm: np.ndarray  # [B, T] bool: the detection rule fires
    first_detection: np.ndarray  # [B] int: first alarm step, -1 never
    isolating: np.ndarray  # [B, T, C] bool: the isolation rule fires for candidate c
    first_isolation: np.ndarray  # [B] int: first step some candidate isolates, -1 never
    suspects: np.ndarray  # [B, C] bool: candidates isolating at first_isolation
    final_suspects: np.ndarray  # [B, C] bool: candidates isolating at the last step


def _array(name: str, x, shape: str, kind: type = np.bool_) -> np.ndarray:
    """`x` as an array of `kind` (bool or integer) with the rank of `shape`, else raise."""
    a = np.asarray(x)
    if not np.issubdtype(a.dtype, kind) or a.ndim != shape.count(",") + 1:
        what = "a bool" if kind is np.bool_ else "an int"
        raise ValueError(f"{name} must be {what} array {shape}; got shape {a.shape} {a.dtype}")
    return a


def windowed(detected, suspects, detection=None, isolation=None) -> SeriesVerdict:
    """Persistence rules over per-step verdicts (§5.2).

    detected [B, T] bool, suspects [B, T, C] bool (T >= 1); detection and isolation are
    rule specs (see `rule`); isolation defaults to the detection rule, applied to each
    candidate's suspect sequence.
    """
    det = _array("detected", detected, "[B, T]")
    sus = _array("suspects", suspects, "[B, T, C]")
    if sus.shape[:2] != det.shape or det.shape[1] == 0:
        raise ValueError(
            f"suspects [B, T, C] must match detected [B, T] with T >= 1; got suspects "
            f"{sus.shape}, detected {det.shape}"
        )
    detection = rule(detection)
    isolation = detection if isolation is None else rule(isolation)
    alarm = detection.apply(det)
    isolating = np.moveaxis(isolation.apply(np.moveaxis(sus, 1, -1)), -1, 1)
    first_iso = first_step(isolating.any(axis=-1))
    at_first = isolating[np.arange(det.shape[0]), np.maximum(first_iso, 0)]
    return SeriesVerdict(
        alarm=alarm,
        first_detection=first_step(alarm),
        isolating=isolating,
        first_isolation=first_iso,
        suspects=at_first & (first_iso >= 0)[:, None],
        final_suspects=isolating[:, -1].copy(),
    )


def nominal_steps(onset, n_steps: int) -> np.ndarray:
    """onset [B] int (-1: no fault) -> fault_free [B, n_steps] bool: steps before the onset."""
    on = _array("onset", onset, "[B]", np.integer)
    t = np.arange(_int("n_steps", n_steps))
    return (on[:, None] < 0) | (t < on[:, None])


# ------------------------------------------------------------------------------ metrics


def _level(level) -> float:
    if isinstance(level, bool) or not isinstance(level, int | float) or not 0 < level < 1:
        raise ValueError(f"level must be a confidence level in (0, 1), e.g. 0.95; got {level!r}")
    return float(level)


def _proportion(k: int, n: int, level: float) -> tuple[float, list[float]]:
    """k / n with its Clopper–Pearson interval; NaN when n = 0."""
    if n == 0:
        return math.nan, list(_NAN2)
    ci = stats.binomtest(k, n).proportion_ci(confidence_level=level, method="exact")
    return k / n, [float(ci.low), float(ci.high)]


def _poisson(k: int, level: float) -> list[float]:
    """Exact (Garwood) interval of a Poisson mean from a count k."""
    a = 1 - level
    lo = stats.chi2.ppf(a / 2, 2 * k) / 2 if k > 0 else 0.0
    return [float(lo), float(stats.chi2.ppf(1 - a / 2, 2 * k + 2) / 2)]


def false_alarm_rate(alarm, fault_free, dt_s: float = 1.0, level: float = 0.95) -> dict:
    """Alarms over the fault-free steps: alarm [B, T] bool, fault_free [B, T] bool.

    rate_per_step: fraction of fault-free steps firing (Clopper–Pearson interval);
    onsets_per_hour: alarm onsets per hour of fault-free time, n_steps·dt_s/3600 (exact
    Poisson interval). An onset fires at a fault-free step where the step before did not.
    """
    al = _array("alarm", alarm, "[B, T]")
    ok = _array("fault_free", fault_free, "[B, T]")
    if ok.shape != al.shape:
        raise ValueError(f"fault_free must have alarm's shape {al.shape}; got {ok.shape}")
    if isinstance(dt_s, bool) or not isinstance(dt_s, int | float) or not 0 < dt_s < math.inf:
        raise ValueError(f"dt_s must be a step length in seconds > 0; got {dt_s!r}")
    level = _level(level)
    before = np.concatenate([np.zeros_like(al[:, :1]), al[:, :-1]], axis=1)
    n_steps, n_onsets = int(ok.sum()), int((al & ~before & ok).sum())
    rate, rate_ci = _proportion(int((al & ok).sum()), n_steps, level)
    hours = n_steps * dt_s / 3600
    per_hour = n_onsets / hours if hours else math.nan
    hour_ci = [c / hours for c in _poisson(n_onsets, level)] if hours else list(_NAN2)
    return {
        "rate_per_step": rate,
        "rate_per_step_ci": rate_ci,
        "onsets_per_hour": per_hour,
        "onsets_per_hour_ci": hour_ci,
        "n_steps": n_steps,
        "n_onsets": n_onsets,
        "level": level,
    }


def _median_ci(x: np.ndarray, level: float) -> list[float]:
    """Order statistics [x_(j), x_(n+1-j)] with P(j <= Bin(n, 1/2) <= n-j) >= level."""
    n = x.size
    j = int((stats.binom.cdf(np.arange(n), n, 0.5) <= (1 - level) / 2).sum())
    if j == 0:
        return list(_NAN2)  # too few values for this level (n <= 5 at 95 %)
    s = np.sort(x)
    return [float(s[j - 1]), float(s[n - j])]


def time_to(first, onset, level: float = 0.95) -> dict:
    """Delay in steps from onset to a first detection or isolation: first, onset [B] int.

    Over faulty trajectories (onset >= 0): those with first >= onset give the delay
    first − onset; first == -1 counts in n_missed, first < onset (a false alarm) in
    n_early. mean_ci: t interval; median_ci: order-statistic (binomial) interval;
    p90: linear-interpolated 90th percentile.
    """
    f = _array("first", first, "[B]", np.integer)
    on = _array("onset", onset, "[B]", np.integer)
    if f.shape != on.shape or (f < -1).any() or (on < -1).any():
        raise ValueError(
            f"first and onset must be [B] int arrays of one shape, -1 or a step; got "
            f"first {f.shape} min {f.min(initial=0)}, onset {on.shape} min {on.min(initial=0)}"
        )
    level = _level(level)
    faulty = on >= 0
    found = faulty & (f >= on)
    d = (f - on)[found].astype(np.float64)
    n = d.size
    out = {"n": n, "n_missed": int((faulty & (f == -1)).sum())}
    out["n_early"] = int((faulty & (f >= 0) & (f < on)).sum())
    if n == 0:
        empty = dict.fromkeys(("mean", "median", "p90", "min", "max"), math.nan)
        return out | empty | {"mean_ci": list(_NAN2), "median_ci": list(_NAN2)}
    mean, mean_ci = float(d.mean()), list(_NAN2)
    if n >= 2:
        half = stats.t.ppf((1 + level) / 2, n - 1) * d.std(ddof=1) / math.sqrt(n)
        mean_ci = [mean - float(half), mean + float(half)]
    return out | {
        "mean": mean,
        "mean_ci": mean_ci,
        "median": float(np.median(d)),
        "median_ci": _median_ci(d, level),
        "p90": float(np.percentile(d, 90)),
        "min": float(d.min()),
        "max": float(d.max()),
    }


def missed_within(alarm, onset, deadline: int, level: float = 0.95) -> dict:
    """P(MD within the deadline): alarm [B, T] bool, onset [B] int (-1: no fault).

    A faulty trajectory is found when the rule fires at some step in [onset, onset +
    deadline] (inclusive; steps past T - 1 are not recorded and count as not firing).
    Clopper–Pearson interval over the faulty trajectories.
    """
    al = _array("alarm", alarm, "[B, T]")
    on = _array("onset", onset, "[B]", np.integer)
    if on.shape != al.shape[:1] or (on < -1).any() or (on >= al.shape[1]).any():
        raise ValueError(
            f"onset must be [B] = {al.shape[:1]}, each -1 (no fault) or a step < T = "
            f"{al.shape[1]}; got shape {on.shape}"
        )
    deadline = _int("deadline", deadline, 0)
    level = _level(level)
    faulty = on >= 0
    t = np.arange(al.shape[1])
    window = (t >= on[:, None]) & (t <= on[:, None] + deadline)
    missed = faulty & ~(al & window).any(axis=1)
    p, ci = _proportion(int(missed.sum()), int(faulty.sum()), level)
    return {
        "p_missed": p,
        "p_missed_ci": ci,
        "n_faulty": int(faulty.sum()),
        "n_missed": int(missed.sum()),
        "deadline": deadline,
        "level": level,
    }


def correct_isolation(suspects, truth, faulty, level: float = 0.95) -> dict:
    """Isolation over faulty trajectories: suspects, truth [B, C] bool, faulty [B] bool.

    correct: suspects include a true candidate; exact: suspects are nonempty and all
    true; both with Clopper–Pearson intervals. mean_suspects: mean suspect count.
    """
    sus = _array("suspects", suspects, "[B, C]")
    tru = _array("truth", truth, "[B, C]")
    fau = _array("faulty", faulty, "[B]")
    if tru.shape != sus.shape or fau.shape != sus.shape[:1]:
        raise ValueError(
            f"truth must have suspects' shape {sus.shape} and faulty [B] = {sus.shape[:1]}; "
            f"got truth {tru.shape}, faulty {fau.shape}"
        )
    level = _level(level)
    sus, tru = sus[fau], tru[fau]
    n = int(fau.sum())
    correct, correct_ci = _proportion(int((sus & tru).any(axis=1).sum()), n, level)
    exact_k = int((sus.any(axis=1) & ~(sus & ~tru).any(axis=1)).sum())
    exact, exact_ci = _proportion(exact_k, n, level)
    return {
        "correct": correct,
        "correct_ci": correct_ci,
        "exact": exact,
        "exact_ci": exact_ci,
        "mean_suspects": float(sus.sum(axis=1).mean()) if n else math.nan,
        "n_faulty": n,
        "level": level,
    }
