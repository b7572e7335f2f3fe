"""Low-level FDI on redundant sensors of one quantity (thesis §3.1.2, Fig. 9; Sturza; App. A).

The checks of one redundant set: parity χ², leave-one-out isolation, the fused WLS value
(the equations are in the package's docstring, `scs_jax.low_level`).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from .._validation import check as _check
from .._validation import check_pfa as _check_pfa
from .._validation import result_dtype as _dtype
from ..parity import node_wls
from ..stats import chi2_threshold, expected_pmd, noncentrality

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
