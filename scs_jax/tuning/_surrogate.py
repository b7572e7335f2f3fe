"""System rates of per-node thresholds on a `TrialStats`, hard and smooth (Eqs. 3.4, 3.6).

Hard: the engine's decisions, r_ti = [dof_ti ≥ 1 and D_ti > T_i(dof_ti)], d_t = OR_i r_ti.
Smooth: on a log scale r_ti ≈ sigmoid((log D_ti − log T_i) / τ), and the OR is the exact
soft OR of one trial's indicators, d_t ≈ 1 − Π_i (1 − p_ti), summed in log space. As
τ → 0 it becomes the hard rates. Nodes with dof 0 never reject (masked), D = +inf always
rejects (exact-value conflict; constant, so no NaN gradient), D = NaN never rejects.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import Array

from .._validation import traced as _traced
from ._data import TrialStats, _costs, _weights
from ._thresholds import AbstractThresholds, PfaLogits


class Rates(NamedTuple):
    """System-level rates (scalars; P(MD) per mode [n_modes]); smooth or hard."""

    fom: Array
    pfa: Array
    pmd: Array
    pmd_modes: Array


class TuningBatch(eqx.Module):
    """A `TrialStats` in the form the rate kernels use, computed once per batch by
    `prepare` (the gradient tuner's `update` takes one per step).

    stat: [n, m] D where tested, else −inf. log_d: [n, m] log D where live, else 0.
    live: [n, m] tested and 0 < D < inf. sure: [n] some tested node has D = +inf (always
    detected). idx: [n, m] dof − 1, clipped into the threshold table. mode: [n].
    max_dof: static, the threshold table's size (`TrialStats.max_dof`).
    """

    stat: Array
    log_d: Array
    live: Array
    sure: Array
    idx: Array
    mode: Array
    max_dof: int = eqx.field(static=True)


def _prepare(stats: TrialStats, dtype) -> TuningBatch:
    stat = stats.statistic.astype(dtype)
    valid = stats.dof > 0
    live = valid & (stat > 0) & (stat < jnp.inf)  # D = 0 or NaN: never rejects
    sure = jnp.any(valid & (stat == jnp.inf), axis=-1)
    log_d = jnp.log(jnp.where(live, stat, 1.0))  # the where keeps log 0 / inf out
    idx = jnp.clip(stats.dof - 1, 0, stats.max_dof - 1)
    stat = jnp.where(valid, stat, -jnp.inf)
    return TuningBatch(stat, log_d, live, sure, idx, stats.mode, stats.max_dof)


_prepare_jit = jax.jit(_prepare, static_argnames="dtype")


def prepare(stats: TrialStats, dtype: Any = None) -> TuningBatch:
    """`stats` as a `TuningBatch` in `dtype` (default: the statistic's floating dtype,
    or the default float for an integer one)."""
    if not isinstance(stats, TrialStats):
        raise ValueError(f"prepare needs a TrialStats; got {stats!r}.")
    return _prepare_jit(stats, _float_dtype(stats) if dtype is None else jnp.dtype(dtype))


def _float_dtype(stats: TrialStats):
    dtype = jnp.result_type(stats.statistic)
    return dtype if jnp.issubdtype(dtype, jnp.floating) else jnp.result_type(float)


def _per_trial(table: Array, idx: Array) -> Array:
    """table [max_dof, m] at each trial's dof: [n, m] (a where-chain; max_dof is small)."""
    out = jnp.broadcast_to(table[:1], idx.shape)
    for k in range(1, table.shape[0]):
        out = jnp.where(idx == k, table[k : k + 1], out)
    return out


def _detect_soft(log_table, p: TuningBatch, tau):
    """d_t = 1 − Π_i (1 − sigmoid((log D − log T) / τ)) over live nodes; 1 if sure. [n]"""
    z = (_per_trial(log_table, p.idx) - p.log_d) / tau
    log_keep = jnp.where(p.live, jax.nn.log_sigmoid(z), 0.0)  # log(1 − p_ti)
    return jnp.where(p.sure, 1.0, -jnp.expm1(jnp.sum(log_keep, axis=-1)))


def _detect_hard(table, p: TuningBatch):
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


def _rates_prepared(param, theta, p: TuningBatch, weights, tau, c1, c2):
    table = param.table(theta, p.max_dof)
    if tau is None:
        d = _detect_hard(table, p)
    else:
        d = _detect_soft(jnp.log(table), p, tau)
    return _aggregate(d, p.mode, weights, c1, c2)


def _rates(param, theta, stats, weights, tau, c1, c2):
    return _rates_prepared(param, theta, _prepare(stats, theta.dtype), weights, tau, c1, c2)


_rates_jit = jax.jit(_rates, static_argnames=("param", "c1", "c2"))
_rates_prepared_jit = jax.jit(_rates_prepared, static_argnames=("param", "c1", "c2"))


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
    if tau is not None and not _traced(tau) and not tau > 0:
        raise ValueError(f"tau must be > 0 (or None for hard thresholds); got {tau!r}.")
    c1, c2 = _costs(c1, c2)
    if _traced(theta):
        return _rates(param, theta, stats, w, tau, c1, c2)
    tau_ = None if tau is None else jnp.asarray(tau, jnp.result_type(theta))
    return _rates_jit(param, jnp.asarray(theta), stats, w, tau_, c1, c2)
