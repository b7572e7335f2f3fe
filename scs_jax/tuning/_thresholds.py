"""How unconstrained parameters θ become per-node thresholds: `PfaLogits` (SCS, logit
P(FA) through `chi2_threshold`, Eq. 2.13) and `LogThreshold` (FT, log T on the range).

Each parametrization serves both tuners: the smooth one through `table` (differentiable in
θ) and the exact coordinate search through `scores` and cuts (rejection iff score > cut).
"""

from __future__ import annotations

import abc
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from ..consistency import AbstractConsistencyTest, ChiSquare, FixedThreshold
from ..stats import chi2_threshold

PFA_RANGE = (1e-12, 0.5)  # the range of `optimal_pfa`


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
