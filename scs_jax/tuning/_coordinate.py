"""Exact coordinate-wise maximisation of the hard training FOM (`coordinate_search`),
for either parametrization: one node at a time, the FOM is a step function of its cut."""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import jax.numpy as jnp
import numpy as np

from ._data import TrialStats, TuneResult, _costs, _weights
from ._thresholds import AbstractThresholds, PfaLogits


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
