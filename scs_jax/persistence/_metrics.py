"""Metrics of diagnosis over time, with intervals: alarms over fault-free steps, time
to detect or isolate, P(MD) within a deadline, correct isolation."""

from __future__ import annotations

import math

import numpy as np
from scipy import stats

from ._rules import _int
from ._series import _array

_NAN2 = [math.nan, math.nan]


def _level(level) -> float:
    if isinstance(level, bool) or not isinstance(level, int | float) or not 0 < level < 1:
        raise ValueError(f"level must be a confidence level in (0, 1), e.g. 0.95; got {level!r}")
    return float(level)


def proportion_interval(k: int, n: int, level: float) -> tuple[float, list[float]]:
    """k / n with its Clopper–Pearson interval; NaN when n = 0."""
    if n == 0:
        return math.nan, list(_NAN2)
    ci = stats.binomtest(k, n).proportion_ci(confidence_level=level, method="exact")
    return k / n, [float(ci.low), float(ci.high)]


def poisson_interval(k: int, level: float) -> list[float]:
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
    rate, rate_ci = proportion_interval(int((al & ok).sum()), n_steps, level)
    hours = n_steps * dt_s / 3600
    per_hour = n_onsets / hours if hours else math.nan
    hour_ci = [c / hours for c in poisson_interval(n_onsets, level)] if hours else list(_NAN2)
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
    p, ci = proportion_interval(int(missed.sum()), int(faulty.sum()), level)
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
    correct, correct_ci = proportion_interval(int((sus & tru).any(axis=1).sum()), n, level)
    exact_k = int((sus.any(axis=1) & ~(sus & ~tru).any(axis=1)).sum())
    exact, exact_ci = proportion_interval(exact_k, n, level)
    return {
        "correct": correct,
        "correct_ci": correct_ci,
        "exact": exact,
        "exact_ci": exact_ci,
        "mean_suspects": float(sus.sum(axis=1).mean()) if n else math.nan,
        "n_faulty": n,
        "level": level,
    }
