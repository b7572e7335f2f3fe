"""The tuners' data: per-node statistics of a batch of trials, computed once; what a
tuning returns; and the checks and selections every tuner shares."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jax import Array

from .._validation import concrete as _concrete
from .._validation import count as _count
from .._validation import seed as _seed
from ..consistency import AbstractConsistencyTest, ChiSquare
from ..diagnosis import detect, resolve_mode
from ..model import CompiledModel
from ..montecarlo import Trials, chunks


class TrialStats(eqx.Module):
    """Per-node statistics of a batch of trials, and each trial's fault mode.

    statistic: [n, n_nodes] float, the test's statistic (SCS: D; FT: the range).
        A NaN statistic never rejects, as in the engine (`trial_stats` refuses NaN at a
        tested node; a TrialStats built by hand may hold them and they count so).
    dof: [n, n_nodes] int, m − 1 over the node's available values (0: not tested).
    mode: [n] int, −1 for a nominal trial, k for fault mode k.
    max_dof: static, the largest dof a node can have (`model.max_dof`): the size of the
        threshold table, fixed so that batches of fresh trials share one compilation.
    """

    statistic: Array
    dof: Array
    mode: Array
    max_dof: int = eqx.field(static=True)

    def __check_init__(self):
        s, d, m = (np.shape(x) for x in (self.statistic, self.dof, self.mode))
        if len(s) != 2 or d != s or m != s[:1]:
            raise ValueError(
                "TrialStats: statistic and dof must have shape [n, n_nodes] and mode [n]; "
                f"got statistic {s}, dof {d}, mode {m}."
            )
        for name in ("dof", "mode"):
            if not jnp.issubdtype(jnp.asarray(getattr(self, name)).dtype, jnp.integer):
                raise ValueError(f"TrialStats.{name} must be an integer array.")
        if not isinstance(self.max_dof, int | np.integer) or self.max_dof < 1:
            raise ValueError(f"TrialStats.max_dof must be an int >= 1; got {self.max_dof!r}.")
        dof, mode = _concrete(self.dof), _concrete(self.mode)
        if dof is not None and dof.size and not 0 <= dof.min() <= dof.max() <= self.max_dof:
            raise ValueError(
                f"TrialStats: dof must lie in [0, max_dof={self.max_dof}]; "
                f"got {dof.min()}…{dof.max()}."
            )
        if mode is not None and mode.size and mode.min() < -1:
            raise ValueError(f"TrialStats.mode must be -1 (nominal) or >= 0; got {mode.min()}.")

    @property
    def n_trials(self) -> int:
        return int(np.shape(self.mode)[0])

    @property
    def n_nodes(self) -> int:
        return int(np.shape(self.statistic)[1])


class TuneResult(NamedTuple):
    """Tuned thresholds.

    values: [n_nodes] P(FA) (SCS) or threshold (FT) per node.
    theta: [n_nodes] the unconstrained parameters.
    test: the engine's consistency test with these thresholds (`diagnose(test=...)`).
    tested: [n_nodes] bool, nodes with dof ≥ 1 in some training trial; the others keep
        their initial values.
    history: per step (numpy arrays): step, tau, loss, fom/pfa/pmd (surrogate),
        hard_fom/hard_pfa/hard_pmd (hard thresholds, same trials, before the step),
        multiplier (of the P(FA) bound), values [steps, n_nodes]; and
        calibration_shift [1], the final common logit shift that met the bound (0 when
        none was needed or asked). Empty for `coordinate_search`.
    seconds: wall time of the tuning (compilation included).
    """

    values: np.ndarray
    theta: np.ndarray
    test: AbstractConsistencyTest
    tested: np.ndarray
    history: dict[str, np.ndarray]
    seconds: float


def _sample_chunks(model, sampler, n_trials, seed, chunk_size, fn):
    """`fn(trials, n)` over fixed-shape chunks of sampled, checked trials (the last one
    padded); `seed` and `chunk_size` are checked before the first sample."""
    seed, chunk_size = _seed(seed), _count("chunk_size", chunk_size, 1)
    for start, n, trials in chunks(model, sampler, n_trials, seed=seed, chunk_size=chunk_size):
        yield start, n, fn(trials, n)


def trial_stats(
    model: CompiledModel,
    sampler: Callable[[Array, np.ndarray], Trials],
    mode: Sequence[int] | np.ndarray,
    *,
    seed: int,
    test: AbstractConsistencyTest | None = None,
    chunk_size: int = 8192,
    consistency_mode: str | Any = "one_pass",
) -> TrialStats:
    """Detect (no isolation) `len(mode)` sampled trials and keep their node statistics.

    `consistency_mode` ("one_pass" or "global", as `diagnose(mode=...)`): in the global
    mode there is one test, the whole model, so the tuner tunes one P(FA).

    Args:
        sampler: `sampler(keys, index) -> Trials` (as for `montecarlo.run`); trial t
            uses key t of `trial_keys(seed, n)` and row t of the sampler's fault table.
        mode: [n] fault mode of each trial, −1 nominal.
        test: whose statistic to keep; default `ChiSquare` (D). `FixedThreshold(0.0)`
            keeps the FT range. Thresholds do not matter here.
        chunk_size: trials per `detect` call; all chunks have this shape (one compile).

    Raises ValueError if a tested node's statistic is NaN (a node the engine could not
    test, e.g. readings so large that their squares overflow): counted as "no
    rejection", it would pass for a miss in a faulty trial and spare a false alarm in a
    nominal one.
    """
    mode = np.asarray(mode)
    if mode.ndim != 1 or mode.size == 0 or not np.issubdtype(mode.dtype, np.integer):
        raise ValueError(f"mode must be a non-empty 1-D integer array [n_trials]; got {mode!r}.")
    test = ChiSquare(0.01) if test is None else test
    checking = resolve_mode(consistency_mode)
    tests = checking.test_names(model)
    stat, dof = [], []

    def run(trials, n):
        nodes = detect(
            model, trials.readings, test=test, params=trials.params, mode=consistency_mode
        )
        return np.asarray(nodes.statistic)[:n], np.asarray(nodes.dof)[:n]

    for _, _, (s, d) in _sample_chunks(model, sampler, len(mode), seed, chunk_size, run):
        stat.append(s)
        dof.append(d)
    stat, dof = np.concatenate(stat), np.concatenate(dof)
    bad = np.isnan(stat) & (dof > 0)
    if bad.any():
        t, i = (int(x[0]) for x in np.nonzero(bad))
        raise ValueError(
            f"trial_stats: the statistic of test {tests[i]!r} is NaN in trial {t} "
            f"(dof {dof[t, i]}; {int(bad.sum())} NaN statistics in all): the engine could not "
            "test the node there, e.g. the sampler's readings are so large that their "
            "squares overflow. A NaN never rejects, so it would count as a miss; make the "
            "readings finite and moderate, or NaN (missing)."
        )
    return TrialStats(
        jnp.asarray(stat),
        jnp.asarray(dof),
        jnp.asarray(mode, jnp.int32),
        max(checking.max_dof(model), 1),
    )


# ------------------------------------------------------------------ shared checks


def _weights(weights, stats: TrialStats | None = None) -> np.ndarray:
    """`weights` normalised to sum 1; with `stats`, checked against its fault modes."""
    w = np.asarray(weights, dtype=float)
    if w.ndim != 1 or w.size == 0 or not np.all(np.isfinite(w) & (w >= 0)) or w.sum() <= 0:
        raise ValueError(
            f"weights must be a non-empty 1-D array of P(fault_k) >= 0, not all 0; got {weights!r}."
        )
    if stats is not None:
        mode = _concrete(stats.mode)
        if mode is not None:
            counts = np.bincount(mode + 1, minlength=w.size + 1)
            if mode.max(initial=-1) >= w.size:
                raise ValueError(
                    f"stats hold fault mode {mode.max()} but weights give only {w.size} modes."
                )
            missing = [k for k in range(w.size) if counts[k + 1] == 0]
            if counts[0] == 0 or missing:
                what = "nominal trials" if counts[0] == 0 else f"trials of mode {missing[0]}"
                raise ValueError(f"stats hold no {what}: every rate needs some.")
    return w / w.sum()


def _costs(c1: float, c2: float) -> tuple[float, float]:
    if not (c1 >= 0 and c2 >= 0 and c1 + c2 > 0 and math.isfinite(c1 + c2)):
        raise ValueError(f"c1, c2 must be finite, >= 0 and not both 0; got {c1!r}, {c2!r}.")
    return float(c1), float(c2)


def _n_nominal(stats: TrialStats) -> int:
    return int(np.sum(np.asarray(stats.mode) < 0))


def _pfa_upper(pfa, n_nominal: int, z: float):
    """P(FA) plus `z` binomial standard errors over `n_nominal` trials (host side: the
    margin `max_system_pfa` is checked with)."""
    return pfa + z * np.sqrt(np.maximum(pfa * (1 - pfa), 0) / n_nominal)


# -------------------------------------------------------------- rows and columns


def _columns(stats: TrialStats, cols: np.ndarray) -> TrialStats:
    return TrialStats(stats.statistic[:, cols], stats.dof[:, cols], stats.mode, stats.max_dof)


def _rows(stats: TrialStats, rows: np.ndarray) -> TrialStats:
    return TrialStats(stats.statistic[rows], stats.dof[rows], stats.mode[rows], stats.max_dof)


def _split_nominal(stats: TrialStats) -> tuple[TrialStats, TrialStats]:
    """(training, calibration): every other nominal trial goes to calibration."""
    nominal = np.flatnonzero(np.asarray(stats.mode) < 0)
    held = np.zeros(stats.n_trials, bool)
    held[nominal[1::2]] = True
    return _rows(stats, np.flatnonzero(~held)), _rows(stats, np.flatnonzero(held))
