"""FT (fixed-threshold) tuning, given its best chance: per-node thresholds on the range
statistic, from nominal quantiles, by the gradient tuner on log T, polished by the exact
coordinate search."""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np
import optax

from ._coordinate import coordinate_search
from ._data import TrialStats, TuneResult
from ._gradient import tune
from ._thresholds import LogThreshold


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
