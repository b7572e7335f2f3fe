"""The thesis's baselines: one P(FA) at every node, the best of a grid (`uniform_sweep`),
and the node-level analytic optimum of §3.3.2 (`analytic_pfa`, with λ estimated per node
by `node_noncentrality`)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..stats import optimal_pfa
from ._data import TrialStats, _costs, _n_nominal, _pfa_upper, _weights
from ._surrogate import _rates_jit
from ._thresholds import PFA_RANGE, PfaLogits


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
    ub = _pfa_upper(pfa_, _n_nominal(stats), bound_z)
    allowed = np.ones(grid.size, bool) if max_system_pfa is None else ub <= max_system_pfa
    if not allowed.any():
        raise ValueError(f"no grid P(FA) meets max_system_pfa={max_system_pfa}.")
    best = int(np.argmax(np.where(allowed, fom_, -np.inf)))
    return Sweep(grid, fom_, pfa_, np.asarray(r.pmd), float(grid[best]), best)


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
