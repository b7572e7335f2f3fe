"""Counts of a batch of diagnoses and the metrics with confidence intervals."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np

from ..diagnosis import DEFAULT_PFA, Diagnosis
from ..model import CompiledModel


class Tally(NamedTuple):
    """Integer counts; add tallies of chunks with `+` via `Tally.merge`."""

    nominal: int = 0  # trials with no fault
    false_alarms: int = 0  # nominal trials detected
    faulty: int = 0  # trials with a fault
    detected: int = 0  # faulty trials detected
    correct: int = 0  # faulty trials whose faulty objects a suspect covers
    suspects: int = 0  # suspects summed over detected faulty trials
    extra: int = 0  # suspects beyond one covering suspect, over detected faulty trials
    isolation_failed: int = 0  # detected trials (any) with no suspect
    any_detected: int = 0  # detected trials, nominal or faulty
    extra_correct: int = 0  # suspects beyond the covering one, over correct isolations

    def merge(self, other: Tally) -> Tally:
        return Tally(*(a + b for a, b in zip(self, other, strict=True)))


def tally(diag: Diagnosis, faulty: np.ndarray, masks: np.ndarray) -> Tally:
    """Count one batch.

    A suspect *covers* a trial's fault when the objects it suspends include every faulty
    object (a group covers a fault of its members); the isolation is correct when some
    suspect covers the fault.
    """
    det = np.asarray(diag.detected)
    sus = np.asarray(diag.suspects)
    faulty = np.asarray(faulty, dtype=bool)
    has_fault = faulty.any(axis=1)
    # covers[t, k]: candidate k suspends every faulty object of trial t.
    covers = ~np.any(faulty[:, None, :] & ~masks[None, :, :], axis=2) & has_fault[:, None]
    correct = np.any(sus & covers, axis=1)
    n_sus = sus.sum(axis=1)
    df = det & has_fault
    return Tally(
        nominal=int((~has_fault).sum()),
        false_alarms=int((det & ~has_fault).sum()),
        faulty=int(has_fault.sum()),
        detected=int(df.sum()),
        correct=int(correct.sum()),
        suspects=int(n_sus[df].sum()),
        extra=int((n_sus - correct)[df].sum()),
        isolation_failed=int((det & ~np.asarray(diag.isolated)).sum()),
        any_detected=int(det.sum()),
        extra_correct=int((n_sus - 1)[df & correct].sum()),
    )


def wilson(k: int, n: int, level: float = 0.95) -> tuple[float, float, float]:
    """Proportion k/n with its Wilson score interval: (p, lo, hi); NaNs when n = 0."""
    if n == 0:
        return (math.nan, math.nan, math.nan)
    from scipy.stats import norm

    z = float(norm.ppf(0.5 + level / 2))
    p = k / n
    denom = 1 + z**2 / n
    centre = (p + z**2 / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / denom
    # Clamp: rounding can put a bound a hair past p when k = 0 or k = n.
    return (p, min(p, max(0.0, centre - half)), max(p, min(1.0, centre + half)))


def false_alarms(
    model: CompiledModel,
    readings,
    *,
    pfa: float = DEFAULT_PFA,
    mode: Any = "one_pass",
    level: float = 0.95,
    params: Mapping[str, Mapping[str, Any]] | None = None,
) -> list[dict]:
    """Each test's rejection rate on nominal readings [n, n_sensors] against the P(FA)
    it was asked for: one row per test (one-pass: the tested nodes; global: the model)
    with `rate`, its Wilson interval `lo`/`hi`, `requested`, and `consistent` (the
    requested P(FA) lies in the interval). A node whose values share a reading
    (`CompiledModel.lint`) shows up here as an excess."""
    from ..diagnosis import detect, resolve_mode

    stats = detect(model, readings, pfa=pfa, mode=mode, params=params)
    reject, dof = np.asarray(stats.reject), np.asarray(stats.dof)
    names = resolve_mode(mode).test_names(model)
    n = reject.shape[0]
    rows = []
    for j, name in enumerate(names):
        if not np.any(dof[:, j] >= 1):
            continue  # never tested
        p, lo, hi = wilson(int(reject[:, j].sum()), n, level)
        rows.append(
            {
                "test": name,
                "rate": p,
                "lo": lo,
                "hi": hi,
                "requested": float(pfa),
                "consistent": bool(lo <= pfa <= hi),
                "trials": n,
            }
        )
    return rows


def fom_interval(pfa: Sequence[float], pmd: Sequence[float], c1: float = 1.0, c2: float = 1.0):
    """The FOM (Eq. 3.6) of P(FA) and P(MD), each [value, lo, hi], with its interval: the
    two half-widths combined in quadrature (independent trial sets). [fom, lo, hi]."""
    f = 1 - (c1 * pfa[0] + c2 * pmd[0]) / (c1 + c2)
    half = math.hypot(c1 * (pfa[2] - pfa[1]) / 2, c2 * (pmd[2] - pmd[1]) / 2) / (c1 + c2)
    return [f, f - half, f + half]


def metrics(t: Tally, *, c1: float = 1.0, c2: float = 1.0, level: float = 0.95) -> dict:
    """System-level metrics with `level` confidence intervals ([value, lo, hi]).

    pfa: false alarms / nominal trials. pmd: undetected / faulty trials.
    fom: Eq. 3.6 from them; its interval combines the two Wilson half-widths in
        quadrature (independent trial sets).
    correct_isolation_detected / _all: correct isolations over detected faulty trials /
        over all faulty trials (SPEC §10.9: both denominators).
    mean_suspects, mean_extra_suspects: over detected faulty trials (a trial with no
        suspect counts 0 extra); mean_extra_suspects_correct: over correct isolations
        (the size of the superstructure beyond the faulty object).
    isolation_failed: detected trials (nominal or faulty) with no suspect, over detected.
    """
    pfa = wilson(t.false_alarms, t.nominal, level)
    pmd = wilson(t.faulty - t.detected, t.faulty, level)
    out: dict[str, Any] = {"trials": {"nominal": t.nominal, "faulty": t.faulty}}
    out["pfa"], out["pmd"] = list(pfa), list(pmd)
    out["fom"] = fom_interval(pfa, pmd, c1, c2) if t.nominal and t.faulty else [math.nan] * 3
    out["correct_isolation_detected"] = list(wilson(t.correct, t.detected, level))
    out["correct_isolation_all"] = list(wilson(t.correct, t.faulty, level))
    out["mean_suspects"] = t.suspects / t.detected if t.detected else math.nan
    out["mean_extra_suspects"] = t.extra / t.detected if t.detected else math.nan
    out["mean_extra_suspects_correct"] = t.extra_correct / t.correct if t.correct else math.nan
    out["isolation_failed"] = list(wilson(t.isolation_failed, t.any_detected, level))
    return out
