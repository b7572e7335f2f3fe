"""Parity space: weighted least squares, residuals and the decision scalar D (thesis §2.1.1).

Two forms:

- `node_wls`: the constraint-suspension node, where every value measures one scalar
  (H = a column of ones, N = 1). This is what the engine calls at every node;
  `node_wls_columns` is the same fit with the node's m values given as m arrays (the
  family kernels' layout), computed elementwise.
- `parity`: a general geometry `z = H x + e`.

Both take a validity mask: invalid entries (missing sensors, unavailable messages) drop
out and reduce the dof. Zero variances are legal (an exact value, e.g. a command read in
software): exact values fix the estimate, the others are tested against it, and exact
values that disagree give D = +inf (always rejected). Nothing divides by zero, and an
invalid entry's value is never read, so a NaN there cannot leak into the result.

A valid entry that cannot be weighed is an inconsistency, never a pass: in `node_wls`
a NaN value (a relation that returned NaN, e.g. `log` of a negative reading), a
negative or NaN variance (a callable `q` that returned one), or a sum that overflows to
NaN (inf − inf) gives D = +inf with the dof unchanged, so the node rejects.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array, lax

__all__ = ["NodeFit", "ParityFit", "node_wls", "node_wls_columns", "parity"]


class NodeFit(NamedTuple):
    """Result of `node_wls`: scalars (batch by vmap)."""

    estimate: Array  # x̂, the WLS estimate (Eq. 2.2)
    variance: Array  # var(x̂) = 1 / Σ w_i; 0 when an exact value fixes it
    statistic: Array  # D = Σ w_i (z_i − x̂)² (Eq. 2.8); +inf on an exact conflict
    dof: Array  # m − 1 over valid values (int32), 0 when fewer than two


class ParityFit(NamedTuple):
    """Result of `parity`."""

    estimate: Array  # x̂ [N]
    residual: Array  # f = z − H x̂ [M], 0 where invalid
    statistic: Array  # D = fᵀ W f over non-exact rows; +inf if exact rows conflict
    dof: Array  # M_valid − rank(H_valid) (int32)


def _exact_tol(z: Array, exact: Array) -> Array:
    # Exact values computed along different paths may differ by rounding only.
    scale = jnp.max(jnp.where(exact, jnp.abs(z), 0.0), initial=1.0)
    return 64 * jnp.finfo(z.dtype).eps * scale


def node_wls(values: Array, variances: Array, valid: Array) -> NodeFit:
    """WLS at a same-quantity node.

    Args:
        values: z [m].
        variances: σ² [m], ≥ 0.
        valid: [m] bool; invalid entries are ignored (their value may be NaN).

    With w_i = 1/σ_i² over the valid non-exact values: x̂ = Σ w_i z_i / Σ w_i and
    D = Σ w_i (z_i − x̂)², dof = m_valid − 1. If any valid value is exact (σ² = 0),
    x̂ is the exact value (their mean) and var(x̂) = 0. D = +inf where a valid value is
    NaN, a valid variance is negative or NaN, or D overflows to NaN (dof unchanged).
    """
    z = jnp.where(valid, values, 0.0)
    exact = valid & (variances == 0)
    noisy = valid & ~exact
    # A negative (or NaN) variance weighs NaN, so that D comes out NaN, then +inf.
    inverse = jnp.where(variances > 0, 1.0 / jnp.where(noisy, variances, 1.0), jnp.nan)
    w = jnp.where(noisy, inverse, 0.0)
    w_sum = jnp.sum(w)
    n_exact = jnp.sum(exact)
    x_wls = jnp.sum(w * z) / jnp.where(w_sum > 0, w_sum, 1.0)
    x_exact = jnp.sum(jnp.where(exact, z, 0.0)) / jnp.maximum(n_exact, 1).astype(z.dtype)
    has_exact = n_exact > 0
    x_hat = jnp.where(has_exact, x_exact, x_wls)
    # Masked slots add an exact 0: w · (0 − x̂)² would be 0 · inf = NaN once x̂² overflows.
    d = jnp.sum(jnp.where(noisy, w * (z - x_hat) ** 2, 0.0))
    spread = jnp.max(jnp.where(exact, z, -jnp.inf)) - jnp.min(jnp.where(exact, z, jnp.inf))
    conflict = (n_exact >= 2) & ~(spread <= _exact_tol(z, exact))  # a NaN spread conflicts
    d = jnp.where(conflict | jnp.isnan(d), jnp.inf, d)
    # No value at all: the estimate is unknown (var = inf); its value 0 is a placeholder.
    var_hat = jnp.where(
        has_exact, 0.0, jnp.where(w_sum > 0, 1.0 / jnp.where(w_sum > 0, w_sum, 1.0), jnp.inf)
    )
    dof = jnp.maximum(jnp.sum(valid, dtype=jnp.int32) - 1, 0)
    return NodeFit(x_hat, var_hat.astype(z.dtype), d, dof)


def fold(op: Callable[[Array, Array], Array], xs: Sequence[Array]) -> Array:
    """op applied left to right over xs (a reduction over a node's values, unrolled)."""
    out = xs[0]
    for x in xs[1:]:
        out = op(out, x)
    return out


def _fits(scalar, dtype) -> bool:
    """Whether jnp.where would keep `dtype` with this Python scalar as the other operand."""
    if isinstance(scalar, bool):
        return dtype == np.bool_
    if isinstance(scalar, int):
        return dtype != np.bool_
    return isinstance(scalar, float) and jnp.issubdtype(dtype, jnp.inexact)


def where(cond: Array, x, y) -> Array:
    """`jnp.where(cond, x, y)` as one `lax.select`, without the nested jit that each
    `jnp.where` adds to a trace (~390 of them in the spacecraft's isolation kernel:
    a tenth of its tracing and lowering). For a bool cond and operands of one dtype
    (or Python scalars of the other's kind); anything else goes to `jnp.where`."""
    arrays = [a for a in (x, y) if isinstance(a, jax.Array | np.ndarray)]
    dtypes = {jnp.dtype(a.dtype) for a in arrays}
    if len(dtypes) != 1 or jnp.dtype(getattr(cond, "dtype", np.float64)) != np.bool_:
        return jnp.where(cond, x, y)
    dtype = dtypes.pop()
    for a in (x, y):
        if not isinstance(a, jax.Array | np.ndarray) and not _fits(a, dtype):
            return jnp.where(cond, x, y)
    shape = np.broadcast_shapes(*(np.shape(a) for a in (cond, x, y)))

    def full(a):
        if not isinstance(a, jax.Array | np.ndarray):
            return lax.full(shape, a, dtype)
        if a.shape == shape:
            return a
        return lax.broadcast_in_dim(a, shape, tuple(range(len(shape) - a.ndim, len(shape))))

    return lax.select(full(cond), full(x), full(y))


def node_wls_columns(
    values: Sequence[Array], variances: Sequence[Array], valid: Sequence[Array]
) -> NodeFit:
    """`node_wls` with the node's m values as m arrays of one shape (each [...]; a
    batch of nodes and trials): the same formulas, reductions unrolled into elementwise
    folds, so that XLA fuses the whole test into one loop instead of a reduction per
    sum. Fields of the result have that shape.

    Written in `lax` ops: each jnp operator is a nested jit whose Python overhead, for
    the few hundred operations here, was a fifth of the first trace of a kernel."""
    add, mul, div, and_ = lax.add, lax.mul, lax.div, lax.bitwise_and
    dtype = values[0].dtype
    # Constants of the operands' dtypes: lax does not promote (x64 makes 1 an int64).
    f0, f1 = np.zeros((), dtype), np.ones((), dtype)
    i0, i1, i2 = np.int32(0), np.int32(1), np.int32(2)

    def count(flags):
        return fold(add, [lax.convert_element_type(f, jnp.int32) for f in flags])

    z = [where(a, x, 0.0) for x, a in zip(values, valid, strict=True)]
    exact = [and_(a, lax.eq(s, f0)) for s, a in zip(variances, valid, strict=True)]
    noisy = [and_(a, lax.bitwise_not(e)) for a, e in zip(valid, exact, strict=True)]
    w = [
        where(nz, where(lax.gt(s, f0), div(f1, where(nz, s, 1.0)), jnp.nan), 0.0)
        for s, nz in zip(variances, noisy, strict=True)
    ]
    w_sum = fold(add, w)
    positive = lax.gt(w_sum, f0)
    n_exact = count(exact)
    x_wls = div(
        fold(add, [mul(wi, zi) for wi, zi in zip(w, z, strict=True)]), where(positive, w_sum, 1.0)
    )
    x_exact = fold(add, [where(e, zi, 0.0) for e, zi in zip(exact, z, strict=True)])
    x_exact = div(x_exact, lax.convert_element_type(lax.max(n_exact, i1), dtype))
    has_exact = lax.gt(n_exact, i0)
    x_hat = where(has_exact, x_exact, x_wls)
    d = fold(
        add,
        [
            where(nz, mul(wi, lax.integer_pow(lax.sub(zi, x_hat), 2)), 0.0)
            for nz, wi, zi in zip(noisy, w, z, strict=True)
        ],
    )
    hi = fold(lax.max, [where(e, zi, -jnp.inf) for e, zi in zip(exact, z, strict=True)])
    lo = fold(lax.min, [where(e, zi, jnp.inf) for e, zi in zip(exact, z, strict=True)])
    scale = fold(lax.max, [where(e, lax.abs(zi), 0.0) for e, zi in zip(exact, z, strict=True)])
    tol = mul(np.asarray(64 * jnp.finfo(dtype).eps, dtype), lax.max(scale, f1))
    # a NaN spread conflicts
    conflict = and_(lax.ge(n_exact, i2), lax.bitwise_not(lax.le(lax.sub(hi, lo), tol)))
    d = where(lax.bitwise_or(conflict, lax.ne(d, d)), jnp.inf, d)  # d != d: NaN
    var_hat = where(has_exact, 0.0, where(positive, div(f1, where(positive, w_sum, 1.0)), jnp.inf))
    dof = lax.max(lax.sub(count(valid), i1), i0)
    return NodeFit(x_hat, var_hat, d, dof)


def parity(H: Array, values: Array, variances: Array, valid: Array) -> ParityFit:
    """Parity-space fit for a general geometry z = H x + e (Eqs. 2.2–2.8).

    Args:
        H: [M, N] measurement geometry.
        values: z [M]; variances: σ² [M] ≥ 0; valid: [M] bool.

    Exact rows (σ² = 0) are equality constraints H_e x = z_e, solved with the noisy
    rows by the KKT system (pseudo-inverse, so that invalid rows and a rank-deficient
    H_e need no special case). dof = M_valid − rank(H_valid).
    """
    m, n = H.shape
    z = where(valid, values, 0.0)
    exact = valid & (variances == 0)
    noisy = valid & ~exact
    w = where(noisy, 1.0 / where(noisy, variances, 1.0), 0.0)
    he = where(exact[:, None], H, 0.0)
    kkt = jnp.block([[H.T @ (w[:, None] * H), he.T], [he, jnp.zeros((m, m), H.dtype)]])
    rhs = jnp.concatenate([H.T @ (w * z), where(exact, z, 0.0)])
    x_hat = (jnp.linalg.pinv(kkt) @ rhs)[:n]
    f = where(valid, z - H @ x_hat, 0.0)
    d = jnp.sum(w * f**2)
    exact_res = jnp.max(where(exact, jnp.abs(f), 0.0), initial=0.0)
    d = where(exact_res > 1e3 * _exact_tol(z, exact), jnp.inf, d)
    rank = jnp.linalg.matrix_rank(where(valid[:, None], H, 0.0))
    dof = jnp.maximum(jnp.sum(valid, dtype=jnp.int32) - rank.astype(jnp.int32), 0)
    return ParityFit(x_hat, f, d, dof)
