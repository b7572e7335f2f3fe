"""Automatic per-node threshold tuning against the system FOM (thesis §3.3.2, Eqs. 3.4, 3.6).

The thesis gave every node one hand-picked P(FA) and tuned FT thresholds by a grid
around one known fault. Here thresholds are tuned per node, by gradient, against the
*system-level* figure of merit of Monte Carlo trials of a fault mix, and scored on
held-out trials the optimizer never saw:

    stats = trial_stats(model, sampler, mode, seed=1)         # D, dof per node, once
    sweep = uniform_sweep(stats, weights)                     # best single P(FA)
    tuned = tune(stats, weights, init=sweep.best_pfa)         # optax on the surrogate
    report = evaluate(model, sampler, mode, test=tuned.test, weights=weights, seed=2)

**Data** (`trial_stats`, `TrialStats`). Per trial and node, the statistic and its dof
(these do not depend on the thresholds, so a training set is diagnosed once), and per
trial its fault mode: −1 nominal, k = fault mode k. `weights[k]` is P(fault_k) of
Eq. 3.4 (normalised to sum 1; equal weights are Eq. 3.5).

**Rates** (`rates`). With node rejections r_ti = [dof_ti ≥ 1 and D_ti > T_i(dof_ti)] and
trial detections d_t = OR_i r_ti,

    P(FA) = mean of d over nominal trials,  P(MD_k) = mean of 1 − d over mode-k trials,
    P(MD) = Σ_k w_k P(MD_k)  (3.4),          FOM = 1 − (c1 P(FA) + c2 P(MD)) / (c1 + c2)  (3.6)

**Surrogate** (`rates(..., tau=τ)`). On a log scale, r_ti ≈ p_ti = sigmoid((log D_ti −
log T_i) / τ), and the OR is the exact soft OR of one trial's indicators, d_t ≈ 1 −
Π_i (1 − p_ti), summed in log space. As τ → 0 it becomes the hard rates; τ anneals
geometrically. The log scale makes τ dimensionless and the same for every node and dof
(D spans 10⁻¹…10³ here). Nodes with dof 0 never reject (masked), D = +inf always rejects
(exact-value conflict; constant, so no NaN gradient), D = NaN never rejects (as in the
engine).

**Parameters.** `PfaLogits` (SCS): θ_i = logit P(FA)_i, thresholds through the
differentiable `chi2_threshold` (Eq. 2.13), P(FA) kept in [1e-12, 0.5] by projection.
`LogThreshold` (FT): θ_i = log T_i on the range statistic.

**Gradient tuner** (`tune`, a driver over the optax-style pair `gradient_tuner`:
`init`, `update`, `TunerState`). With `max_system_pfa`, P(FA) plus `bound_z` binomial
standard errors must not exceed the bound: an augmented Lagrangian during the descent
(value: the hard training P(FA), gradient: the surrogate's), then a final common shift
of the tuned logits (bisection) until the hard P(FA) of calibration trials the optimizer
never saw meets it: a set's own P(FA) is optimistic once thresholds are fitted to it.

Also: `coordinate_search` (exact coordinate-wise optimum of the hard training FOM,
one node at a time, for either parametrization), `tune_ft` (FT thresholds: the gradient
tuner on log T, then the coordinate search), `uniform_sweep` (one P(FA) at every node,
the thesis's approach), `analytic_pfa` (the node-level optimum of §3.3.2,
`optimal_pfa(dof, λ)` with λ estimated per node), `evaluate` (hard thresholds on held-out
trials, `diagnose` + `montecarlo.tally`, `montecarlo.metrics` intervals) and
`fom_difference` (paired interval of two methods on the same held-out trials).
"""

from ._baselines import DEFAULT_GRID as DEFAULT_GRID
from ._baselines import Sweep as Sweep
from ._baselines import analytic_pfa as analytic_pfa
from ._baselines import node_noncentrality as node_noncentrality
from ._baselines import uniform_sweep as uniform_sweep
from ._coordinate import coordinate_search as coordinate_search
from ._data import TrialStats as TrialStats
from ._data import TuneResult as TuneResult
from ._data import trial_stats as trial_stats
from ._evaluation import Evaluation as Evaluation
from ._evaluation import evaluate as evaluate
from ._evaluation import fom_difference as fom_difference
from ._ft import tune_ft as tune_ft
from ._gradient import GradientTuner as GradientTuner
from ._gradient import TunerState as TunerState
from ._gradient import TunerStep as TunerStep
from ._gradient import gradient_tuner as gradient_tuner
from ._gradient import tune as tune
from ._surrogate import Rates as Rates
from ._surrogate import TuningBatch as TuningBatch
from ._surrogate import prepare as prepare
from ._surrogate import rates as rates
from ._thresholds import PFA_RANGE as PFA_RANGE
from ._thresholds import AbstractThresholds as AbstractThresholds
from ._thresholds import LogThreshold as LogThreshold
from ._thresholds import PfaLogits as PfaLogits

__all__ = [
    "AbstractThresholds",
    "Evaluation",
    "GradientTuner",
    "LogThreshold",
    "PfaLogits",
    "Rates",
    "Sweep",
    "TrialStats",
    "TuneResult",
    "TunerState",
    "TunerStep",
    "TuningBatch",
    "analytic_pfa",
    "coordinate_search",
    "evaluate",
    "fom_difference",
    "gradient_tuner",
    "node_noncentrality",
    "prepare",
    "rates",
    "trial_stats",
    "tune",
    "tune_ft",
    "uniform_sweep",
]
