"""Automatic per-node threshold tuning against the system FOM (thesis §3.3.2, Eqs. 3.4, 3.6).

The thesis gave every node one hand-picked P(FA) and tuned FT thresholds by a grid
around one known fault. Here thresholds are tuned per node, by gradient, against the
*system-level* figure of merit of Monte Carlo trials of a fault mix, and scored on
held-out trials the optimizer never saw:

    stats = trial_stats(model, sampler, mode, seed=1)         # D, dof per node, once
    sweep = uniform_sweep(stats, weights)                     # best single P(FA)
    tuned = tune(stats, weights, init=sweep.best_pfa)         # optax on the surrogate
    report = evaluate(model, sampler, mode, test=tuned.test, weights=weights, seed=2)

**Data.** A `TrialStats` holds, per trial and node, the statistic and its dof (these do
not depend on the thresholds, so a training set is diagnosed once), and per trial its
fault mode: −1 nominal, k = fault mode k. `weights[k]` is P(fault_k) of Eq. 3.4
(normalised to sum 1; equal weights are Eq. 3.5).

**Rates.** With node rejections r_ti = [dof_ti ≥ 1 and D_ti > T_i(dof_ti)] and trial
detections d_t = OR_i r_ti,

    P(FA) = mean of d over nominal trials,  P(MD_k) = mean of 1 − d over mode-k trials,
    P(MD) = Σ_k w_k P(MD_k)  (3.4),          FOM = 1 − (c1 P(FA) + c2 P(MD)) / (c1 + c2)  (3.6)

**Surrogate.** On a log scale, r_ti ≈ p_ti = sigmoid((log D_ti − log T_i) / τ), and the OR
is the exact soft OR of one trial's indicators, d_t ≈ 1 − Π_i (1 − p_ti), summed in log
space. As τ → 0 it becomes the hard rates; τ anneals geometrically. The log scale makes
τ dimensionless and the same for every node and dof (D spans 10⁻¹…10³ here). Nodes with
dof 0 never reject (masked), D = +inf always rejects (exact-value conflict; constant,
so no NaN gradient), D = NaN never rejects (as in the engine).

**Parameters.** `PfaLogits` (SCS): θ_i = logit P(FA)_i, thresholds through the
differentiable `chi2_threshold` (Eq. 2.13), P(FA) kept in [1e-12, 0.5] by projection.
`LogThreshold` (FT): θ_i = log T_i on the range statistic.

**Constraint.** `max_system_pfa`: P(FA) plus `bound_z` binomial standard errors must
not exceed the bound. An augmented Lagrangian during the descent (value: the hard training
P(FA), gradient: the surrogate's), then a final common shift of the tuned logits
(bisection) until the hard P(FA) of calibration trials the optimizer never saw meets it:
a set's own P(FA) is optimistic once thresholds are fitted to it.

Also: `coordinate_search` (exact coordinate-wise optimum of the hard training FOM,
one node at a time, for either parametrization), `analytic_pfa` (the node-level
optimum of §3.3.2, `optimal_pfa(dof, λ)` with λ estimated per node), `evaluate`
(hard thresholds on held-out trials, `diagnose` + `montecarlo.tally`, Wilson intervals)
and `fom_difference` (paired interval of two methods on the same held-out trials).
"""

from __future__ import annotations

import abc
import math
import time
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax import Array

from .consistency import AbstractConsistencyTest, ChiSquare, FixedThreshold
from .engine import detect, diagnose, resolve_mode
from .model import CompiledModel
from .montecarlo import Tally, Trials, _chunks, _count, _seed, metrics, tally, wilson
from .stats import chi2_threshold, optimal_pfa
from .suspensions import candidate_masks

__all__ = [
    "AbstractThresholds",
    "Evaluation",
    "LogThreshold",
    "PfaLogits",
    "Rates",
    "Sweep",
    "TrialStats",
    "TuneResult",
    "analytic_pfa",
    "coordinate_search",
    "evaluate",
    "fom_difference",
    "node_noncentrality",
    "rates",
    "trial_stats",
    "tune",
    "tune_ft",
    "uniform_sweep",
]

PFA_RANGE = (1e-12, 0.5)  # the range of `optimal_pfa`
_ADAM = optax.adam(0.1)  # one object, so repeated default calls share the compiled step


# ------------------------------------------------------------------------------- data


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


def _concrete(x) -> np.ndarray | None:
    return None if isinstance(x, jax.core.Tracer) else np.asarray(x)


def _sample_chunks(model, sampler, n_trials, seed, chunk_size, fn):
    """`fn(trials, n)` over fixed-shape chunks of sampled, checked trials (the last one
    padded); `seed` and `chunk_size` are checked before the first sample."""
    seed, chunk_size = _seed(seed), _count("chunk_size", chunk_size, 1)
    for start, n, trials in _chunks(model, sampler, n_trials, seed, chunk_size):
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


def _weights(weights, stats: TrialStats | None = None) -> np.ndarray:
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


# --------------------------------------------------------------------- parametrizations


class AbstractThresholds(eqx.Module):
    """How unconstrained parameters θ [n_nodes] become per-node thresholds.

    Hard decisions for `coordinate_search` are expressed as `score > cut(θ)`, with a score
    per trial and node that does not depend on θ (SCS: −log p-value; FT: the range).
    """

    @abc.abstractmethod
    def table(self, theta: Array, max_dof: int) -> Array:
        """Thresholds [max_dof, n_nodes] for dof = 1 … max_dof."""

    @abc.abstractmethod
    def init(self, value, n_nodes: int) -> Array:
        """θ [n_nodes] from a parameter value (scalar or [n_nodes]) in the user's units."""

    @abc.abstractmethod
    def values(self, theta: Array) -> np.ndarray:
        """The user's parameter (P(FA) or threshold) per node, from θ."""

    @abc.abstractmethod
    def test(self, theta: Array) -> AbstractConsistencyTest:
        """The engine's consistency test with these thresholds."""

    @abc.abstractmethod
    def project(self, theta: Array) -> Array:
        """θ clipped into the valid range (applied after every update)."""

    @abc.abstractmethod
    def scores(self, statistic: Array, dof: Array) -> np.ndarray:
        """[n, n_nodes] float64; rejection iff score > cut. −inf where never rejected."""

    @abc.abstractmethod
    def cut_range(self) -> tuple[float, float]:
        """Range of cuts that θ's range allows."""

    @abc.abstractmethod
    def cut(self, theta: Array) -> np.ndarray:
        """[n_nodes] cuts of θ."""

    @abc.abstractmethod
    def from_cut(self, cut: np.ndarray) -> np.ndarray:
        """θ of the cuts."""

    @abc.abstractmethod
    def top_cut(self, largest: float) -> float:
        """The cut placed above every training score when `largest` is the largest."""


def _chi2_logsf_int(x: np.ndarray, k: np.ndarray) -> np.ndarray:
    """log P(χ²_k > x) for integer k ≥ 1, x ≥ 0 (+inf allowed), in closed form (NumPy).

    With y = x/2: even k = 2m, sf = e^−y Σ_{j<m} y^j / j!; odd k = 2m + 1,
    sf = e^−y (erfcx(√y) + Σ_{1≤j≤m} y^(j−½) / Γ(j + ½)). In log space, so it never
    underflows; 100× faster than an incomplete-gamma evaluation (what coordinate search
    needs for every trial and node).
    """
    from scipy.special import erfcx, gammaln, logsumexp

    y = np.asarray(x, float) / 2
    k = np.asarray(k)
    out = np.full(y.shape, -np.inf)
    finite = np.isfinite(y)
    for kk in np.unique(k[finite]):
        sel = finite & (k == kk)
        ys = y[sel]
        m = int(kk) // 2
        log_y = np.log(np.maximum(ys, np.finfo(float).tiny))  # y = 0: the j = 0 term only
        if kk % 2 == 0:
            j = np.arange(m)[:, None]
            terms = j * log_y[None, :] - gammaln(j + 1)
        else:
            j = np.arange(1, m + 1)[:, None]
            terms = (j - 0.5) * log_y[None, :] - gammaln(j + 0.5)
            terms = np.concatenate([np.log(erfcx(np.sqrt(ys)))[None, :], terms])
        out[sel] = -ys + logsumexp(terms, axis=0)
    return out


class PfaLogits(AbstractThresholds):
    """SCS: θ = logit P(FA) per node; T = χ²⁻¹(1 − P(FA) | dof) by `chi2_threshold`
    (Eq. 2.13, differentiable); P(FA) kept in [pfa_min, pfa_max] by projection."""

    pfa_min: float = PFA_RANGE[0]
    pfa_max: float = PFA_RANGE[1]

    def __check_init__(self):
        if not 0 < self.pfa_min < self.pfa_max < 1:
            raise ValueError(
                f"PfaLogits: need 0 < pfa_min < pfa_max < 1; got {self.pfa_min}, {self.pfa_max}."
            )

    def table(self, theta, max_dof):
        dofs = jnp.arange(1, max_dof + 1, dtype=theta.dtype)[:, None]
        return chi2_threshold(jax.nn.sigmoid(theta)[None, :], dofs)

    def init(self, value, n_nodes):
        p = np.broadcast_to(np.asarray(value, dtype=float), (n_nodes,))
        if not np.all((p >= self.pfa_min) & (p <= self.pfa_max)):
            raise ValueError(
                f"init P(FA) must lie in [{self.pfa_min:g}, {self.pfa_max:g}]; got {value!r}."
            )
        return jnp.asarray(np.log(p) - np.log1p(-p))

    def values(self, theta):
        return np.asarray(jax.nn.sigmoid(jnp.asarray(theta)))

    def test(self, theta):
        return ChiSquare(np.clip(self.values(theta), self.pfa_min, self.pfa_max))

    def project(self, theta):
        lo, hi = (math.log(p) - math.log1p(-p) for p in (self.pfa_min, self.pfa_max))
        return jnp.clip(theta, lo, hi)

    def scores(self, statistic, dof):
        stat, dof = np.asarray(statistic, float), np.asarray(dof)
        ok = (dof > 0) & ~np.isnan(stat)
        s = np.full(stat.shape, -np.inf)
        s[ok] = -_chi2_logsf_int(stat[ok], dof[ok])
        return s

    def cut_range(self):
        return -math.log(self.pfa_max), -math.log(self.pfa_min)

    def cut(self, theta):
        return -np.log(self.values(theta))

    def from_cut(self, cut):
        p = np.exp(-np.asarray(cut, float))
        return np.log(p) - np.log1p(-p)

    def top_cut(self, largest):
        lo, hi = self.cut_range()
        return (max(largest, lo) + hi) / 2 if largest < hi else hi


class LogThreshold(AbstractThresholds):
    """FT: θ = log T per node on the range statistic (max − min > T, §2.2.1)."""

    def table(self, theta, max_dof):
        return jnp.broadcast_to(jnp.exp(theta)[None, :], (max_dof, theta.shape[0]))

    def init(self, value, n_nodes):
        t = np.broadcast_to(np.asarray(value, dtype=float), (n_nodes,))
        if not np.all(t > 0):
            raise ValueError(f"init thresholds must be > 0; got {value!r}.")
        return jnp.asarray(np.log(t))

    def values(self, theta):
        return np.exp(np.asarray(theta))

    def test(self, theta):
        return FixedThreshold(self.values(theta))

    def project(self, theta):
        return jnp.clip(theta, -700.0, 700.0)

    def scores(self, statistic, dof):
        stat, dof = np.asarray(statistic, float), np.asarray(dof)
        return np.where((dof > 0) & ~np.isnan(stat), stat, -np.inf)

    def cut_range(self):
        return 0.0, math.inf

    def cut(self, theta):
        return self.values(theta)

    def from_cut(self, cut):
        return np.log(np.asarray(cut, float))

    def top_cut(self, largest):
        return 2 * largest if largest > 0 else 1.0


# -------------------------------------------------------------------------------- rates


class Rates(NamedTuple):
    """System-level rates (scalars; P(MD) per mode [n_modes]); smooth or hard."""

    fom: Array
    pfa: Array
    pmd: Array
    pmd_modes: Array


class _Prepared(NamedTuple):
    """A `TrialStats` in the form the kernels use (computed once per batch)."""

    stat: Array  # [n, m] D
    log_d: Array  # [n, m] log D where live, else 0
    live: Array  # [n, m] tested, 0 < D < inf
    sure: Array  # [n] some tested node has D = +inf: always detected
    idx: Array  # [n, m] dof − 1, clipped into the threshold table
    mode: Array  # [n]


def _prepare(stats: TrialStats, dtype) -> _Prepared:
    stat = stats.statistic.astype(dtype)
    valid = stats.dof > 0
    live = valid & (stat > 0) & (stat < jnp.inf)  # D = 0 or NaN: never rejects
    sure = jnp.any(valid & (stat == jnp.inf), axis=-1)
    log_d = jnp.log(jnp.where(live, stat, 1.0))  # the where keeps log 0 / inf out
    idx = jnp.clip(stats.dof - 1, 0, stats.max_dof - 1)
    return _Prepared(jnp.where(valid, stat, -jnp.inf), log_d, live, sure, idx, stats.mode)


_prepare_jit = jax.jit(_prepare, static_argnames="dtype")


def _per_trial(table: Array, idx: Array) -> Array:
    """table [max_dof, m] at each trial's dof: [n, m] (a where-chain; max_dof is small)."""
    out = jnp.broadcast_to(table[:1], idx.shape)
    for k in range(1, table.shape[0]):
        out = jnp.where(idx == k, table[k : k + 1], out)
    return out


def _detect_soft(log_table, p: _Prepared, tau):
    """d_t = 1 − Π_i (1 − sigmoid((log D − log T) / τ)) over live nodes; 1 if sure. [n]"""
    z = (_per_trial(log_table, p.idx) - p.log_d) / tau
    log_keep = jnp.where(p.live, jax.nn.log_sigmoid(z), 0.0)  # log(1 − p_ti)
    return jnp.where(p.sure, 1.0, -jnp.expm1(jnp.sum(log_keep, axis=-1)))


def _detect_hard(table, p: _Prepared):
    """The engine's decision: some node with dof ≥ 1 has D > T. [n]"""
    return jnp.any(p.stat > _per_trial(table, p.idx), axis=-1).astype(table.dtype)


def _aggregate(d, mode, weights, c1, c2):
    dtype = d.dtype
    k = weights.shape[0]
    nominal = mode < 0
    onehot = mode[:, None] == jnp.arange(k, dtype=mode.dtype)[None, :]
    pfa = jnp.sum(jnp.where(nominal, d, 0.0)) / jnp.sum(nominal).astype(dtype)
    miss = jnp.where(onehot, 1 - d[:, None], 0.0)
    pmd_modes = jnp.sum(miss, axis=0) / jnp.sum(onehot, axis=0).astype(dtype)
    pmd = jnp.sum(weights.astype(dtype) * pmd_modes)
    return Rates(1 - (c1 * pfa + c2 * pmd) / (c1 + c2), pfa, pmd, pmd_modes)


def _rates_prepared(param, theta, p: _Prepared, max_dof, weights, tau, c1, c2):
    table = param.table(theta, max_dof)
    if tau is None:
        d = _detect_hard(table, p)
    else:
        d = _detect_soft(jnp.log(table), p, tau)
    return _aggregate(d, p.mode, weights, c1, c2)


def _rates(param, theta, stats, weights, tau, c1, c2):
    p = _prepare(stats, theta.dtype)
    return _rates_prepared(param, theta, p, stats.max_dof, weights, tau, c1, c2)


_rates_jit = jax.jit(_rates, static_argnames=("param", "c1", "c2"))
_rates_prepared_jit = jax.jit(_rates_prepared, static_argnames=("param", "max_dof", "c1", "c2"))


def rates(
    theta: Array,
    stats: TrialStats,
    weights: Sequence[float],
    *,
    param: AbstractThresholds | None = None,
    tau: float | None = None,
    c1: float = 1.0,
    c2: float = 1.0,
) -> Rates:
    """System P(FA), P(MD) (Eq. 3.4), FOM (Eq. 3.6) of thresholds θ on `stats`.

    tau None: hard thresholds, exactly the engine's decisions. tau > 0: the smooth
    surrogate (log-scale sigmoid, soft OR), differentiable in θ (use `jax.grad` on it).
    θ: [n_nodes] in `param`'s parametrization (default `PfaLogits`: logit P(FA)).
    """
    param = PfaLogits() if param is None else param
    w = jnp.asarray(_weights(weights, stats), jnp.result_type(theta))
    if tau is not None and not isinstance(tau, jax.core.Tracer) and not tau > 0:
        raise ValueError(f"tau must be > 0 (or None for hard thresholds); got {tau!r}.")
    c1, c2 = _costs(c1, c2)
    if isinstance(theta, jax.core.Tracer):
        return _rates(param, theta, stats, w, tau, c1, c2)
    tau_ = None if tau is None else jnp.asarray(tau, jnp.result_type(theta))
    return _rates_jit(param, jnp.asarray(theta), stats, w, tau_, c1, c2)


# ------------------------------------------------------------------------------- tuning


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


def _tau_schedule(tau, steps: int) -> Callable[[int], float]:
    if callable(tau):
        return lambda i: float(tau(i))
    if np.ndim(tau) == 0:
        t0 = t1 = float(tau)
    else:
        t0, t1 = (float(t) for t in tau)
    if not (t0 > 0 and t1 > 0):
        raise ValueError(f"tau must be > 0 (a value or a (start, end) pair); got {tau!r}.")
    return lambda i: t0 * (t1 / t0) ** (i / max(steps - 1, 1))


def _step(theta, opt_state, mult, p, weights, tau, bound, *, max_dof, param, optimizer, c1, c2):
    """One optimizer step on −FOM + ψ(g, mult): `bound` = (max P(FA), z, penalty) arrays.

    Without a requested bound the caller passes max P(FA) = 1, which every rate meets: the
    multiplier stays 0 and ψ adds nothing, and the two cases share one compilation.
    """
    limit, bound_z, penalty = bound
    n_nominal = jnp.sum(p.mode < 0).astype(theta.dtype)
    hard = _rates_prepared(param, theta, p, max_dof, weights, None, c1, c2)

    def violation(pfa):
        # In FOM units (what a unit of P(FA) costs in Eq. 3.6), so the multiplier is O(1):
        # the FOM gained per unit of P(FA) allowed.
        ub = pfa + bound_z * jnp.sqrt(jnp.maximum(pfa * (1 - pfa), 0) / n_nominal)
        return c1 / (c1 + c2) * (ub - limit)

    def loss_fn(th):
        r = _rates_prepared(param, th, p, max_dof, weights, tau, c1, c2)
        # The value is the hard training violation, the gradient the surrogate's: at a
        # large τ the surrogate P(FA) is far above the hard one and would inflate the
        # multiplier.
        g_soft = violation(r.pfa)
        g = jax.lax.stop_gradient(violation(hard.pfa) - g_soft) + g_soft
        # Augmented Lagrangian of the inequality g <= 0 (Bertsekas' ψ form).
        active = mult + penalty * g >= 0
        psi = jnp.where(active, mult * g + penalty / 2 * g**2, -(mult**2) / (2 * penalty))
        return psi - r.fom, (r, g)

    (loss, (r, g)), grad = jax.value_and_grad(loss_fn, has_aux=True)(theta)
    with jax.numpy_dtype_promotion("standard"):  # optax mixes Python floats and int32 counts
        updates, opt_state = optimizer.update(grad, opt_state, theta)
    new = param.project(optax.apply_updates(theta, updates))
    mult = jnp.maximum(mult + penalty * g, 0.0)
    return new, opt_state, mult, loss, r, hard


_step_jit = jax.jit(_step, static_argnames=("max_dof", "param", "optimizer", "c1", "c2"))


def _calibrate(param, theta, p, max_dof, weights, c1, c2, bound, bound_z):
    """Shift θ by one common s ≤ 0 (bisection) until the hard P(FA) of the calibration
    trials + bound_z·se ≤ bound. Returns (θ, s); s = 0 when it already holds."""
    n_nom = int(np.sum(np.asarray(p.mode) < 0))

    def ok(s):
        th = param.project(theta + s)
        q = float(_rates_prepared_jit(param, th, p, max_dof, weights, None, c1, c2).pfa)
        return q + bound_z * math.sqrt(max(q * (1 - q), 0.0) / n_nom) <= bound, th

    good, _ = ok(0.0)
    if good:
        return theta, 0.0
    lo, hi = -60.0, 0.0  # shifts of the logits; -60 reaches pfa_min from anywhere
    best = ok(lo)[1]
    for _ in range(40):
        mid = (lo + hi) / 2
        good, th = ok(mid)
        lo, hi, best = (mid, hi, th) if good else (lo, mid, best)
    return best, lo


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


def tune(
    data: TrialStats | Callable[[int], TrialStats],
    weights: Sequence[float],
    *,
    param: AbstractThresholds | None = None,
    init: Any = 0.01,
    optimizer: optax.GradientTransformation | None = None,
    steps: int = 200,
    tau: float | tuple[float, float] | Callable[[int], float] = (0.5, 0.05),
    c1: float = 1.0,
    c2: float = 1.0,
    max_system_pfa: float | None = None,
    bound_z: float = 0.0,
    penalty: float = 10.0,
    calibration: TrialStats | None = None,
) -> TuneResult:
    """Tune per-node thresholds by gradient descent on the surrogate −FOM.

    Args:
        data: a fixed training set, or `data(step) -> TrialStats` for fresh trials each
            step (same shapes every step: one compilation).
        weights: [n_modes] P(fault_k) (Eq. 3.4), normalised.
        param: `PfaLogits()` (SCS, default) or `LogThreshold()` (FT).
        init: initial P(FA) (or threshold), scalar or [n_nodes].
        optimizer: any `optax.GradientTransformation`; default `optax.adam(0.1)` (θ are
            logits: 0.1 moves a P(FA) by ~10 % per step).
        steps: optimizer steps.
        tau: surrogate temperature on the log scale: constant, (start, end) annealed
            geometrically, or a function of the step.
        c1, c2: FOM costs of false alarms and missed detections (Eq. 3.6).
        max_system_pfa: optional bound on the system P(FA): P(FA) + `bound_z` binomial
            standard errors must not exceed it. During the descent: an augmented
            Lagrangian (penalty parameter `penalty`) on the training P(FA). At the end,
            the tuned θ are shifted together, if needed, until the hard P(FA) of
            *calibration* trials meets it: thresholds tuned on a set fit its nominal
            trials, so that set's P(FA) is optimistic (it underestimates a held-out
            one), and a bound checked there would not hold on fresh trials.
        calibration: the trials for that final check (their nominal ones). Default:
            every other nominal trial of `data`, kept from the optimizer; with fresh
            trials, one more batch, `data(steps)`.

    Only nodes tested (dof ≥ 1) in some trial of the (first) batch are tuned; the others
    keep their initial values. Returns a `TuneResult` (the final iterate).
    """
    t0 = time.perf_counter()
    param = PfaLogits() if param is None else param
    optimizer = _ADAM if optimizer is None else optimizer
    if not isinstance(optimizer, optax.GradientTransformation):
        raise ValueError(f"optimizer must be an optax.GradientTransformation; got {optimizer!r}.")
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
        raise ValueError(f"steps must be an int >= 1; got {steps!r}.")
    if max_system_pfa is not None and not 0 < max_system_pfa < 1:
        raise ValueError(f"max_system_pfa must lie in (0, 1); got {max_system_pfa!r}.")
    if not (bound_z >= 0 and penalty > 0):
        raise ValueError(f"bound_z must be >= 0 and penalty > 0; got {bound_z!r}, {penalty!r}.")
    c1, c2 = _costs(c1, c2)
    schedule = _tau_schedule(tau, steps)
    fresh = callable(data)
    stats = data(0) if fresh else data
    if not isinstance(stats, TrialStats):
        raise ValueError(
            f"data must be a TrialStats or a function step -> TrialStats; got {stats!r}."
        )
    w_np = _weights(weights, stats)
    if max_system_pfa is not None and calibration is None and not fresh:
        stats, calibration = _split_nominal(stats)
    dtype = jnp.result_type(stats.statistic)
    if not jnp.issubdtype(dtype, jnp.floating):
        dtype = jnp.result_type(float)
    w = jnp.asarray(w_np, dtype)
    # Untested nodes drop out of the kernels altogether (here 19 of 47 nodes).
    tested = np.asarray(jnp.any(stats.dof > 0, axis=0))
    cols = np.flatnonzero(tested)
    full = np.array(param.project(param.init(init, stats.n_nodes).astype(dtype)))
    theta = jnp.asarray(full[cols])
    with jax.numpy_dtype_promotion("standard"):
        opt_state = optimizer.init(theta)
    mult = jnp.zeros((), dtype)
    bound = None if max_system_pfa is None else float(max_system_pfa)
    bound_arrays = tuple(
        jnp.asarray(v, dtype) for v in (1.0 if bound is None else bound, bound_z, penalty)
    )
    statics = dict(max_dof=stats.max_dof, param=param, optimizer=optimizer, c1=c1, c2=c2)
    keys = ("loss", "fom", "pfa", "pmd", "hard_fom", "hard_pfa", "hard_pmd", "multiplier")
    hist: dict[str, list] = {k: [] for k in ("step", "tau", *keys, "values")}
    prepared = _prepare_jit(_columns(stats, cols), dtype)
    for i in range(steps):
        if fresh and i > 0:
            stats = data(i)
            _weights(w_np, stats)
            prepared = _prepare_jit(_columns(stats, cols), dtype)
        tau_i = schedule(i)
        new, opt_state, mult_new, loss, r, hard = _step_jit(
            theta, opt_state, mult, prepared, w, jnp.asarray(tau_i, dtype), bound_arrays, **statics
        )
        row = (loss, r.fom, r.pfa, r.pmd, hard.fom, hard.pfa, hard.pmd, mult)
        for k, v in zip(keys, row, strict=True):
            hist[k].append(float(v))
        hist["step"].append(i)
        hist["tau"].append(tau_i)
        full[cols] = np.asarray(theta)
        hist["values"].append(param.values(full))
        theta, mult = new, mult_new
    shift = 0.0
    if bound is not None:
        cal = data(steps) if fresh and calibration is None else calibration
        if np.sum(np.asarray(cal.mode) < 0) == 0:
            raise ValueError("calibration holds no nominal trials.")
        p_cal = _prepare_jit(_columns(cal, cols), dtype)
        theta, shift = _calibrate(
            param, theta, p_cal, stats.max_dof, w, c1, c2, bound, float(bound_z)
        )
    hist["calibration_shift"] = [shift]
    full[cols] = np.asarray(theta)
    history = {k: np.asarray(v) for k, v in hist.items()}
    return TuneResult(
        param.values(full),
        full.copy(),
        param.test(jnp.asarray(full)),
        tested,
        history,
        time.perf_counter() - t0,
    )


# ---------------------------------------------------------------------------- baselines


class Sweep(NamedTuple):
    """Hard FOM of one uniform P(FA) per grid point (numpy arrays [n_grid])."""

    grid: np.ndarray
    fom: np.ndarray
    pfa: np.ndarray
    pmd: np.ndarray
    best_pfa: float
    best_index: int


DEFAULT_GRID = np.logspace(-8, math.log10(0.3), 8 * 8 + 1)  # 8 points per decade


def uniform_sweep(
    stats: TrialStats,
    weights: Sequence[float],
    *,
    grid: Sequence[float] | None = None,
    c1: float = 1.0,
    c2: float = 1.0,
    max_system_pfa: float | None = None,
    bound_z: float = 0.0,
) -> Sweep:
    """The thesis's approach: one P(FA) at every node, the best of a log grid by the hard
    training FOM; with `max_system_pfa`, among the grid points whose training P(FA) plus
    `bound_z` binomial standard errors meets it (the margin `tune` uses)."""
    grid = DEFAULT_GRID if grid is None else np.asarray(grid, float)
    if grid.ndim != 1 or not np.all((grid > 0) & (grid < 1)):
        raise ValueError("grid must be a 1-D array of P(FA) values in (0, 1).")
    w = jnp.asarray(_weights(weights, stats), stats.statistic.dtype)
    c1, c2 = _costs(c1, c2)
    param = PfaLogits(min(PFA_RANGE[0], grid.min()), max(PFA_RANGE[1], grid.max()))
    thetas = jnp.asarray(np.log(grid) - np.log1p(-grid), stats.statistic.dtype)
    thetas = jnp.broadcast_to(thetas[:, None], (grid.size, stats.n_nodes))
    r = jax.vmap(lambda th: _rates_jit(param, th, stats, w, None, c1, c2))(thetas)
    fom_, pfa_ = np.asarray(r.fom), np.asarray(r.pfa)
    n_nom = int(np.sum(np.asarray(stats.mode) < 0))
    ub = pfa_ + bound_z * np.sqrt(np.maximum(pfa_ * (1 - pfa_), 0) / n_nom)
    allowed = np.ones(grid.size, bool) if max_system_pfa is None else ub <= max_system_pfa
    if not allowed.any():
        raise ValueError(f"no grid P(FA) meets max_system_pfa={max_system_pfa}.")
    best = int(np.argmax(np.where(allowed, fom_, -np.inf)))
    return Sweep(grid, fom_, pfa_, np.asarray(r.pmd), float(grid[best]), best)


def coordinate_search(
    stats: TrialStats,
    weights: Sequence[float],
    *,
    param: AbstractThresholds | None = None,
    init: Any = 0.01,
    sweeps: int = 20,
    c1: float = 1.0,
    c2: float = 1.0,
) -> TuneResult:
    """Exact coordinate-wise maximisation of the hard training FOM.

    One node at a time, the others fixed: the FOM as a function of that node's cut is a
    step function whose steps lie at the node's scores on the trials the other nodes do
    not already detect; it is maximised exactly by sorting, and the cut is put at the
    middle of the best interval (above every score: `param.top_cut`). Sweeps over the
    nodes repeat until none improves the FOM (at most `sweeps`). For SCS the score is
    −log(p-value of D), so the search is exact whatever each trial's dof.
    """
    t0 = time.perf_counter()
    param = PfaLogits() if param is None else param
    c1, c2 = _costs(c1, c2)
    w = _weights(weights, stats)
    scores = param.scores(stats.statistic, stats.dof)
    mode = np.asarray(stats.mode)
    n_nodes = stats.n_nodes
    # Cost of each trial's outcome: a nominal trial costs when detected, a faulty one
    # when missed.
    counts = np.bincount(mode + 1, minlength=w.size + 1).astype(float)
    cost = np.where(mode < 0, c1 / counts[0], c2 * w[np.maximum(mode, 0)] / counts[mode + 1])
    cost = cost / (c1 + c2)
    nominal = mode < 0
    theta = np.asarray(param.project(param.init(init, n_nodes)), float)
    cuts = param.cut(theta)
    tested = np.any(np.asarray(stats.dof) > 0, axis=0)
    lo, hi = param.cut_range()
    cuts = np.where(tested, np.clip(cuts, lo, hi), cuts)
    reject = scores > cuts[None, :]
    count = reject.sum(axis=1)
    outcome_cost = np.where(nominal, cost, 0.0), np.where(nominal, 0.0, cost)  # det, miss

    def total(det):
        return float(np.sum(np.where(det, outcome_cost[0], outcome_cost[1])))

    current = total(count > 0)
    for _ in range(sweeps):
        improved = False
        for i in np.flatnonzero(tested):
            others = (count - reject[:, i]) > 0
            s_all = scores[:, i]
            # Trials the other nodes detect, or whose score no cut can change (±inf),
            # cost the same whatever this node's cut.
            free = ~others & np.isfinite(s_all)
            fixed = float(
                np.sum(
                    np.where(
                        others | (s_all == np.inf),
                        outcome_cost[0],
                        np.where(free, 0.0, outcome_cost[1]),
                    )
                )
            )
            order = np.argsort(s_all[free], kind="stable")
            s = s_all[free][order]
            fa, miss = outcome_cost[0][free][order], outcome_cost[1][free][order]
            # Cut between s[j-1] and s[j]: the first j free trials pass, the rest reject.
            cand = (
                fixed
                + np.concatenate([[0.0], np.cumsum(miss)])
                + np.concatenate([np.cumsum(fa[::-1])[::-1], [0.0]])
            )
            real = np.concatenate([[True], s[1:] > s[:-1], [True]])  # no cut splits a tie
            j = int(np.argmin(np.where(real, cand, np.inf)))
            if not cand[j] < current - 1e-15:
                continue
            if s.size == 0 or j == s.size:
                new_cut = param.top_cut(float(s[-1])) if s.size else hi
            elif j == 0:
                new_cut = (lo + s[0]) / 2 if s[0] > lo else lo
            else:
                new_cut = (s[j - 1] + s[j]) / 2
            new_cut = float(np.clip(new_cut, lo, hi))
            rej_i = s_all > new_cut
            new_count = count - reject[:, i] + rej_i
            got = total(new_count > 0)
            if got < current - 1e-15:  # clipping the cut to its range may lose the gain
                cuts[i], current, improved = new_cut, got, True
                reject[:, i], count = rej_i, new_count
        if not improved:
            break
    theta = np.where(tested, param.from_cut(cuts), theta)
    theta = np.asarray(param.project(jnp.asarray(theta)))
    return TuneResult(
        param.values(theta),
        theta,
        param.test(jnp.asarray(theta)),
        tested,
        {},
        time.perf_counter() - t0,
    )


def tune_ft(
    stats: TrialStats,
    weights: Sequence[float],
    *,
    init_quantile: float = 0.999,
    steps: int = 200,
    optimizer: optax.GradientTransformation | None = None,
    tau: float | tuple[float, float] = (0.5, 0.05),
    c1: float = 1.0,
    c2: float = 1.0,
) -> TuneResult:
    """FT thresholds per node, given their best chance: start at each node's nominal
    range quantile `init_quantile`, descend the smooth surrogate on log T with optax,
    then polish with the exact `coordinate_search`. `stats` hold the range statistic
    (`trial_stats(..., test=FixedThreshold(0.0))`). Returns the polished result; its
    `history` is the optax phase's, its `seconds` the whole tuning's."""
    t0 = time.perf_counter()
    param = LogThreshold()
    stat, dof, nominal = (np.asarray(x) for x in (stats.statistic, stats.dof, stats.mode < 0))
    init = np.ones(stats.n_nodes)
    for i in range(stats.n_nodes):
        r = stat[nominal & (dof[:, i] > 0), i]
        r = r[np.isfinite(r) & (r > 0)]
        if r.size:
            init[i] = float(np.quantile(r, init_quantile))
    grad = tune(
        stats,
        weights,
        param=param,
        init=init,
        optimizer=optimizer,
        steps=steps,
        tau=tau,
        c1=c1,
        c2=c2,
    )
    polished = coordinate_search(stats, weights, param=param, init=grad.values, c1=c1, c2=c2)
    return polished._replace(history=grad.history, seconds=time.perf_counter() - t0)


def node_noncentrality(stats: TrialStats, n_modes: int) -> np.ndarray:
    """[n_modes, n_nodes] λ of each fault mode at each node, by the method of moments:
    E[D] = dof + λ for a noncentral χ² (App. A), so λ̂ = max(mean D − mean dof, 0) over
    the mode's trials where the node is tested; +inf if any such D is +inf."""
    stat, dof, mode = (np.asarray(x) for x in (stats.statistic, stats.dof, stats.mode))
    lam = np.zeros((n_modes, stats.n_nodes))
    for k in range(n_modes):
        for i in range(stats.n_nodes):
            sel = (mode == k) & (dof[:, i] > 0) & ~np.isnan(stat[:, i])
            if not sel.any():
                continue
            d = stat[sel, i]
            lam[k, i] = np.inf if np.isinf(d).any() else max(d.mean() - dof[sel, i].mean(), 0.0)
    return lam


def analytic_pfa(
    stats: TrialStats,
    n_modes: int,
    *,
    min_lam: float = 1.0,
    c1: float = 1.0,
    c2: float = 1.0,
    default: float = 0.01,
) -> tuple[np.ndarray, np.ndarray]:
    """The node-level analytic tuning of §3.3.2, per node: `optimal_pfa(dof, λ)`.

    λ is that of the expected fault at the node: the weakest fault mode the node sees
    (λ̂ ≥ `min_lam`, from `node_noncentrality`), which the node must catch. A node that
    sees none gets `optimal_pfa(dof, 0)` (the smallest P(FA), 1e-12); an untested node
    keeps `default`. dof is the node's most common dof. Node-level: it ignores that the
    nodes' false alarms add up in the system P(FA). Returns (pfa [n_nodes], λ [n_nodes]).
    """
    c1, c2 = _costs(c1, c2)
    lam = node_noncentrality(stats, n_modes)
    dof = np.asarray(stats.dof)
    pfa = np.full(stats.n_nodes, float(default))
    chosen = np.zeros(stats.n_nodes)
    for i in range(stats.n_nodes):
        d = dof[:, i][dof[:, i] > 0]
        if not d.size:
            continue
        seen = lam[:, i][lam[:, i] >= min_lam]
        chosen[i] = float(seen.min()) if seen.size else 0.0
        k = int(np.bincount(d).argmax())
        pfa[i] = float(optimal_pfa(float(k), chosen[i], c1, c2))
    return pfa, chosen


# --------------------------------------------------------------------------- evaluation


class Evaluation(NamedTuple):
    """Hard-threshold results on held-out trials.

    metrics: JSON-ready dict, [value, lo, hi] at `level`: fom, pfa, pmd (Eq. 3.4
        weighted), pmd_modes (per mode), and with isolation correct_isolation_detected,
        correct_isolation_all, mean_suspects, mean_extra_suspects, isolation_failed
        (pooled over the faulty trials, `montecarlo.metrics`).
    detected: [n] bool per trial (for `fom_difference`).
    mode: [n] the trials' fault modes.
    """

    metrics: dict
    detected: np.ndarray
    mode: np.ndarray


def _weighted_pmd(pmd_modes: list, w: np.ndarray) -> list:
    v = float(np.dot(w, [p[0] for p in pmd_modes]))
    half = math.sqrt(sum((wk * (p[2] - p[1]) / 2) ** 2 for wk, p in zip(w, pmd_modes, strict=True)))
    return [v, max(v - half, 0.0), min(v + half, 1.0)]


def evaluate(
    model: CompiledModel,
    sampler: Callable[[Array, np.ndarray], Trials],
    mode: Sequence[int] | np.ndarray,
    *,
    test: AbstractConsistencyTest,
    weights: Sequence[float],
    seed: int,
    mode_names: Sequence[str] | None = None,
    isolate: bool = True,
    candidates: str | Sequence = "singles",
    chunk_size: int = 8192,
    c1: float = 1.0,
    c2: float = 1.0,
    level: float = 0.95,
    consistency_mode: str | Any = "one_pass",
) -> Evaluation:
    """Score `test` with hard thresholds on `len(mode)` fresh trials (seed: use one the
    tuning never saw): `diagnose` (or `detect` when `isolate=False`) in fixed-shape chunks.

    The FOM interval combines the Wilson half-widths of P(FA) and of the weighted P(MD)
    (itself the per-mode half-widths, weighted, in quadrature), as `montecarlo.metrics`.
    """
    mode = np.asarray(mode)
    w = _weights(weights)
    c1, c2 = _costs(c1, c2)
    if mode.ndim != 1 or mode.min(initial=-1) < -1 or mode.max(initial=-1) >= w.size:
        raise ValueError(f"mode must be [n] ints in -1 … {w.size - 1}.")
    names = list(mode_names) if mode_names is not None else [f"mode_{k}" for k in range(w.size)]
    if len(names) != w.size:
        raise ValueError(f"mode_names must name the {w.size} modes; got {len(names)}.")
    _, masks = candidate_masks(model, candidates)
    tallies = [Tally() for _ in range(w.size + 1)]  # index 0: nominal
    detected = np.zeros(mode.size, bool)

    def run(trials, n):
        if isolate:
            diag = diagnose(
                model,
                trials.readings,
                test=test,
                params=trials.params,
                candidates=candidates,
                mode=consistency_mode,
            )
        else:
            nodes = detect(
                model, trials.readings, test=test, params=trials.params, mode=consistency_mode
            )
            det = jnp.any(nodes.reject, axis=-1)
            diag = _DetectOnly(det)
        return jax.tree.map(lambda a: np.asarray(a)[:n], diag), np.asarray(trials.faulty)[:n]

    for start, n, (diag, faulty) in _sample_chunks(
        model, sampler, mode.size, seed, chunk_size, run
    ):
        m = mode[start : start + n]
        detected[start : start + n] = diag.detected
        if isolate:
            for k in range(-1, w.size):
                sel = m == k
                if sel.any():
                    sub = jax.tree.map(lambda a, sel=sel: a[sel], diag)
                    tallies[k + 1] = tallies[k + 1].merge(tally(sub, faulty[sel], masks))
    out: dict[str, Any] = {}
    nominal = mode < 0
    out["trials"] = {
        "nominal": int(nominal.sum()),
        "faulty": {names[k]: int((mode == k).sum()) for k in range(w.size)},
    }
    out["pfa"] = list(wilson(int(detected[nominal].sum()), int(nominal.sum()), level))
    pmd_modes = [
        list(wilson(int((~detected[mode == k]).sum()), int((mode == k).sum()), level))
        for k in range(w.size)
    ]
    out["pmd_modes"] = dict(zip(names, pmd_modes, strict=True))
    out["pmd"] = _weighted_pmd(pmd_modes, w)
    f = 1 - (c1 * out["pfa"][0] + c2 * out["pmd"][0]) / (c1 + c2)
    half = math.hypot(
        c1 * (out["pfa"][2] - out["pfa"][1]) / 2, c2 * (out["pmd"][2] - out["pmd"][1]) / 2
    ) / (c1 + c2)
    out["fom"] = [f, f - half, f + half]
    if isolate:
        faulty_tally = Tally()
        for t in tallies[1:]:
            faulty_tally = faulty_tally.merge(t)
        iso = metrics(faulty_tally.merge(tallies[0]), level=level)
        for key in (
            "correct_isolation_detected",
            "correct_isolation_all",
            "mean_suspects",
            "mean_extra_suspects",
            "isolation_failed",
        ):
            out[key] = iso[key]
        out["correct_isolation_modes"] = {
            names[k]: metrics(tallies[k + 1], level=level)["correct_isolation_all"]
            for k in range(w.size)
        }
    return Evaluation(out, detected, mode)


class _DetectOnly(NamedTuple):
    detected: Any


def fom_difference(
    a: Evaluation,
    b: Evaluation,
    weights: Sequence[float],
    *,
    c1: float = 1.0,
    c2: float = 1.0,
    level: float = 0.95,
) -> list[float]:
    """FOM(a) − FOM(b) on the same held-out trials, [value, lo, hi]: a paired normal
    interval (per-trial differences of the two methods' detections), much tighter than
    comparing the two FOM intervals when the methods agree on most trials."""
    if not np.array_equal(a.mode, b.mode):
        raise ValueError("fom_difference needs two evaluations of the same trials.")
    from scipy.stats import norm

    w = _weights(weights)
    c1, c2 = _costs(c1, c2)
    x = a.detected.astype(float) - b.detected.astype(float)
    mode = a.mode
    nominal = x[mode < 0]
    diff = c1 * nominal.mean()
    var = c1**2 * nominal.var(ddof=1) / nominal.size
    for k in range(w.size):
        xk = x[mode == k]
        diff -= c2 * w[k] * xk.mean()  # more detections: fewer missed
        var += (c2 * w[k]) ** 2 * xk.var(ddof=1) / xk.size
    d = -diff / (c1 + c2)
    half = float(norm.ppf(0.5 + level / 2)) * math.sqrt(var) / (c1 + c2)
    return [d, d - half, d + half]
