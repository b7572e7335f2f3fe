"""Monte Carlo harness: chunked trial runs, metrics with confidence intervals, sweeps.

    tally = run(model, sampler, n_trials=100_000, seed=0, pfa=0.003)
    print(metrics(tally))

A *sampler* makes the trials: `sampler(keys, index) -> Trials`, with one PRNG key per
trial and the trials' global indices (so per-trial fault tables can be sliced). Trial t
depends on its key alone, so a run in chunks equals one unchunked run bit for bit, and
memory stays bounded (one chunk of readings and diagnoses at a time).

Sweeps write one JSON line per finished point and skip finished points when rerun, so
an interrupted sweep resumes without redoing or losing work.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import jax
import numpy as np

from .engine import Diagnosis, diagnose
from .model import CompiledModel
from .suspensions import candidate_masks

__all__ = ["Tally", "Trials", "metrics", "run", "sweep", "tally", "wilson"]


class Trials(NamedTuple):
    """A batch of trials: readings [n, n_sensors], which objects are faulty [n, n_objects]
    (all False: a nominal trial), and per-trial component params (or None)."""

    readings: Any
    faulty: np.ndarray
    params: Mapping[str, Mapping[str, Any]] | None = None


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
    if t.nominal and t.faulty:
        f = 1 - (c1 * pfa[0] + c2 * pmd[0]) / (c1 + c2)
        half = math.hypot(c1 * (pfa[2] - pfa[1]) / 2, c2 * (pmd[2] - pmd[1]) / 2) / (c1 + c2)
        out["fom"] = [f, f - half, f + half]
    else:
        out["fom"] = [math.nan] * 3
    out["correct_isolation_detected"] = list(wilson(t.correct, t.detected, level))
    out["correct_isolation_all"] = list(wilson(t.correct, t.faulty, level))
    out["mean_suspects"] = t.suspects / t.detected if t.detected else math.nan
    out["mean_extra_suspects"] = t.extra / t.detected if t.detected else math.nan
    out["mean_extra_suspects_correct"] = t.extra_correct / t.correct if t.correct else math.nan
    out["isolation_failed"] = list(wilson(t.isolation_failed, t.any_detected, level))
    return out


class Progress:
    """A dependency-free progress bar on stderr (silent when disabled)."""

    def __init__(self, total: int, desc: str = "", enabled: bool = True, stream=None):
        self.total, self.desc, self.enabled = total, desc, enabled
        self.done, self.t0 = 0, time.perf_counter()
        self.stream = sys.stderr if stream is None else stream

    def update(self, n: int = 1) -> None:
        self.done += n
        if self.enabled:
            frac = self.done / max(self.total, 1)
            bar = "#" * int(30 * frac)
            self.stream.write(
                f"\r{self.desc} [{bar:<30}] {self.done}/{self.total} "
                f"{time.perf_counter() - self.t0:6.1f}s"
            )
            if self.done >= self.total:
                self.stream.write("\n")
            self.stream.flush()


def trial_keys(seed: int, n_trials: int) -> jax.Array:
    """The keys of trials 0..n−1 of a run with `seed`: split(PRNGKey(seed), n)."""
    return jax.random.split(jax.random.PRNGKey(seed), n_trials)


def run(
    model: CompiledModel,
    sampler: Callable[[jax.Array, np.ndarray], Trials],
    n_trials: int,
    *,
    seed: int = 0,
    chunk_size: int = 10_000,
    progress: bool = False,
    candidates: str | Sequence = "singles",
    **diagnose_kwargs: Any,
) -> Tally:
    """Diagnose `n_trials` sampled trials in chunks and count them.

    Args:
        sampler: `sampler(keys [n], index [n]) -> Trials`.
        chunk_size: trials per chunk (memory bound). Results do not depend on it.
        diagnose_kwargs: passed to `diagnose` (pfa=…, test=…, …).
    """
    if n_trials < 0 or chunk_size < 1:
        raise ValueError(
            f"n_trials must be >= 0 and chunk_size >= 1; got {n_trials}, {chunk_size}."
        )
    keys = trial_keys(seed, n_trials)
    _, masks = candidate_masks(model, candidates)
    total = Tally()
    bar = Progress(n_trials, "trials", progress)
    size = min(chunk_size, n_trials)
    for start in range(0, n_trials, chunk_size):
        n = min(chunk_size, n_trials - start)
        # The last chunk is padded (repeating its last trial) so every chunk has one
        # shape and compiles once; padded rows are not counted.
        index = np.minimum(np.arange(start, start + size), start + n - 1)
        trials = sampler(keys[index], index)
        diag = diagnose(
            model, trials.readings, params=trials.params, candidates=candidates, **diagnose_kwargs
        )
        diag = jax.tree.map(lambda a, n=n: a[:n], diag)
        total = total.merge(tally(diag, np.asarray(trials.faulty)[:n], masks))
        bar.update(n)
    return total


def _key(point: Mapping) -> str:
    return json.dumps(point, sort_keys=True, default=float)


def sweep(
    points: Iterable[Mapping[str, Any]],
    evaluate: Callable[[Mapping[str, Any]], Mapping[str, Any]],
    path: str | os.PathLike | None = None,
    *,
    progress: bool = True,
    desc: str = "sweep",
) -> list[dict]:
    """Evaluate every point, writing `{"point": …, "result": …}` lines to `path` (JSONL).

    Points already in `path` are not evaluated again, so a sweep that was interrupted
    resumes where it stopped. Returns the records in `points` order.
    """
    points = list(points)
    done: dict[str, dict] = {}
    if path is not None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.exists():
            for line in path.read_text().splitlines():
                if line.strip():
                    rec = json.loads(line)
                    done[_key(rec["point"])] = rec
    bar = Progress(len(points), desc, progress)
    bar.done = sum(_key(p) in done for p in points)
    records = []
    for point in points:
        k = _key(point)
        if k not in done:
            rec = {"point": dict(point), "result": dict(evaluate(point))}
            if path is not None:
                with open(path, "a") as f:
                    f.write(json.dumps(rec, default=float) + "\n")
                    f.flush()
                    os.fsync(f.fileno())
            done[k] = rec
            bar.update()
        records.append(done[k])
    return records
