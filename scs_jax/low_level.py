"""Low-level FDI on redundant sensors of one quantity (thesis §3.1.2, Fig. 9; Sturza; App. A).

Redundant sensors of one quantity are checked among themselves before their reading goes
to the constraint model: a single faulty sensor is isolated and dropped, and SCS sees the
set as one sensor carrying the fused value and its variance. A set whose inconsistency no
single sensor explains (e.g. a common-cause failure) is passed up whole, marked suspect,
for constraint suspension to isolate.

Per trial, over the m_a available sensors (NaN = missing), with w_i = 1/σ_i² (H = ones):

    x̂ = Σ w_i z_i / Σ w_i,  var(x̂) = 1 / Σ w_i                (Eqs. 2.2, 2.3)
    D = Σ w_i (z_i − x̂)²,  dof = m_a − 1                       (Eq. 2.8)
    reject = dof ≥ 1 and D > T(pfa, dof) = χ²cdf⁻¹(1 − pfa | dof)  (Eq. 2.13)

Leave-one-out isolation: D_−j, x̂_−j, var_−j are the same over the available sensors other
than j. Sensor j *explains* a rejection when the others pass, dof_−j ≥ 1 and
D_−j ≤ T(isolate_pfa, dof_−j); so isolation needs at least 3 available sensors. If several
explain, the one with the largest normalized residual r_j = |z_j − x̂_−j| / sqrt(σ_j² +
var_−j) is chosen: D = D_−j + r_j², so this is the one whose removal leaves the most
consistent set, the maximum-likelihood single-fault hypothesis (ties: lowest index).

Expected performance of a bias b on sensor j (all m sensors available):

    λ = b² w_j (1 − w_j / Σ w_i) = (b² / σ_j²) S_jj              (Eq. A.20)
      = b² (m − 1) / (m σ²) for equal σ                         (Eq. A.23, Sturza)
    P(MD) = χ²ncdf(T(pfa, m − 1) | m − 1, λ)                    (Eq. 3.3)

with S = I − H (Hᵀ W H)⁻¹ Hᵀ W the parity projection (Eq. 2.7).

Shapes: readings [B, m] (m ≥ 2), sigma [m], pfa scalar; every `LowLevel` field is [B].
Choices: statistic, dof, threshold and reject describe the whole available set; a set
with dof = 0 has T = +inf and never rejects; isolation runs only on a rejected set, so
with fewer than 3 available sensors (a duplex) a rejection always gives `suspect_set`;
an isolated sensor's removal is final (the others were tested at `isolate_pfa`, not
re-tested at `pfa`); with no sensor available, fused = NaN and fused_var = +inf, i.e. a
missing reading for the constraint model.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from .parity import node_wls
from .stats import _check, _check_pfa, _dtype, chi2_threshold, expected_pmd, noncentrality

__all__ = ["LowLevel", "expected_detection", "expected_lambda", "redundant_check"]


class LowLevel(NamedTuple):
    """Result of `redundant_check`, one entry per trial: every field is [B]."""

    statistic: Array  # D over the available sensors (Eq. 2.8)
    dof: Array  # m_available − 1 (int32), 0 when fewer than two
    threshold: Array  # T(pfa, dof) (Eq. 2.13); +inf when dof = 0 (never rejects)
    reject: Array  # bool: dof ≥ 1 and D > T
    isolated: Array  # int32: the sensor isolated and removed, −1 if none
    fused: Array  # WLS value passed on (of the others if one was isolated); NaN if no sensor
    fused_var: Array  # its variance; +inf if no sensor
    suspect_set: Array  # bool: rejected but not isolated; the whole set is suspect


# ---------------------------------------------------------------------------- validation


def _check_sigma(sigma) -> int:
    if np.ndim(sigma) != 1:
        raise ValueError(f"sigma must be a 1-D array [m]; got shape {np.shape(sigma)}")
    m = np.shape(sigma)[0]
    if m < 2:
        raise ValueError(f"sigma must list at least 2 redundant sensors; got m = {m}")
    _check("sigma", sigma, lambda v: np.isfinite(v) & (v > 0), "be finite and positive")
    return m


def _check_scalar_pfa(pfa, name: str) -> None:
    if np.ndim(pfa) != 0:
        raise ValueError(f"{name} must be a scalar; got shape {np.shape(pfa)}")
    _check_pfa(pfa, name)


# ------------------------------------------------------------------------------ kernel


def _one(z: Array, var: Array, t_full: Array, t_loo: Array) -> LowLevel:
    """One trial. z [m] (NaN = missing); var [m]; t_full, t_loo [m]: T by dof, T[0] = inf."""
    m = z.shape[0]
    valid = ~jnp.isnan(z)
    full = node_wls(z, var, valid)
    others = valid[None, :] & ~jnp.eye(m, dtype=bool)  # row j: the available sensors but j
    loo = jax.vmap(node_wls, in_axes=(None, None, 0))(z, var, others)
    threshold = t_full[full.dof]
    reject = full.statistic > threshold
    explains = reject & valid & (loo.dof >= 1) & (loo.statistic <= t_loo[loo.dof])
    resid = jnp.abs(jnp.where(valid, z, 0.0) - loo.estimate)
    score = jnp.where(explains, resid / jnp.sqrt(var + loo.variance), -jnp.inf)
    found = jnp.any(explains)
    best = jnp.argmax(score)
    n_valid = jnp.sum(valid)
    fused = jnp.where(found, loo.estimate[best], full.estimate)
    return LowLevel(
        statistic=full.statistic,
        dof=full.dof,
        threshold=threshold,
        reject=reject,
        isolated=jnp.where(found, best, -1).astype(jnp.int32),
        fused=jnp.where(n_valid > 0, fused, jnp.nan),
        fused_var=jnp.where(found, loo.variance[best], full.variance),
        suspect_set=reject & ~found,
    )


@functools.partial(jax.jit, static_argnums=1)
def _tables(pfas: Array, m: int) -> Array:
    """[2, m]: T(pfa, dof) for (pfa, isolate_pfa) and dof = 0 … m − 1, +inf at dof 0."""
    t = chi2_threshold(pfas[:, None], jnp.arange(1, m, dtype=pfas.dtype)[None, :])
    return jnp.concatenate([jnp.full((2, 1), jnp.inf, pfas.dtype), t], axis=1)


@jax.jit
def _batch(readings: Array, sigma: Array, tables: Array) -> LowLevel:
    # The tables come in computed (one compile per m and dtype): a new batch size then
    # compiles only this WLS kernel, not the chi-square inversion.
    one = jax.vmap(_one, in_axes=(0, None, None, None))
    return one(readings, sigma**2, tables[0], tables[1])


# ------------------------------------------------------------------------------ public


def redundant_check(readings, sigma, pfa, *, isolate_pfa=None) -> LowLevel:
    """Parity check, leave-one-out isolation and fusion of redundant sensors (Fig. 9).

    Args:
        readings: [B, m] readings of one quantity; NaN marks a missing sensor (it drops
            out of that trial only and lowers its dof).
        sigma: [m] sensor standard deviations, finite and > 0, same unit as readings.
        pfa: scalar in (0, 1), the P(FA) of the set's chi-square test (Eq. 2.13).
        isolate_pfa: scalar in (0, 1), the P(FA) at which the others must pass for a sensor
            to explain a rejection; default `pfa`.

    Returns a `LowLevel` of [B] fields: `fused`, `fused_var` are the WLS of all available
    sensors, or of the others when one sensor is isolated (several explaining: the largest
    normalized residual, see the module docstring); a rejection that no single sensor
    explains keeps the WLS of all and sets `suspect_set`. Pure and jit-compatible; the
    floating dtype follows readings and sigma. A new pfa does not recompile.
    """
    m = _check_sigma(sigma)
    if np.ndim(readings) != 2 or np.shape(readings)[1] != m:
        raise ValueError(
            f"readings must have shape [B, m] with m = len(sigma) = {m}; "
            f"got shape {np.shape(readings)}"
        )
    _check_scalar_pfa(pfa, "pfa")
    isolate_pfa = pfa if isolate_pfa is None else isolate_pfa
    _check_scalar_pfa(isolate_pfa, "isolate_pfa")
    dtype = _dtype(readings, sigma)
    tables = _tables(jnp.stack([jnp.asarray(p, dtype) for p in (pfa, isolate_pfa)]), m)
    return _batch(jnp.asarray(readings, dtype), jnp.asarray(sigma, dtype), tables)


def expected_lambda(sigma, j, bias) -> Array:
    """λ of a bias on sensor `j` of the set (Eq. A.20; Eq. A.23 for equal σ).

    sigma: [m], finite, > 0; j: integer index; bias: any shape, λ has its shape.
    λ = b² w_j (1 − w_j / Σ w_i) = b² S_jj / σ_j², which is `stats.noncentrality`.
    """
    _check_sigma(sigma)
    return noncentrality(sigma, j, bias)


def expected_detection(sigma, j, bias, pfa) -> Array:
    """Expected P(MD) of the set's test for a bias on sensor `j` (Eq. 3.3, dof = m − 1).

    P(MD) = χ²ncdf(χ²cdf⁻¹(1 − pfa | m − 1) | m − 1, λ), λ from `expected_lambda`; the
    detection probability is 1 − P(MD). bias and pfa broadcast; the result has their shape.
    """
    m = _check_sigma(sigma)
    return expected_pmd(pfa, m - 1, expected_lambda(sigma, j, bias))
