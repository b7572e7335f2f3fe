"""Missing readings on the shared factorization: each trial's missing rows removed in
the kernel by the deletion formula, so a batch with NaNs keeps the one factorization
per variance group (no factorization per pattern of missing rows).

With Bw the group's whitened parity basis [M, p] (u = Bwᵀ r̃, D = ‖u‖²), removing rows G
is adding a free fault per row: D_G = ‖u‖² − ‖P_G u‖², P_G the projector on the row
space of Bw[G], independent of those rows' readings and variances. Everything follows
from the Gram matrix Ω = Bw Bwᵀ (host, float64 where JAX has it): a Cholesky
Ω[G, G] = L Lᵀ (pivots at rounding level dropped: a row the others already span) gives

    y = L⁻¹ Bw[G] u,  D_G = D − ‖y‖²,  dof_G = dof − rank(L),
    f = L⁻ᵀ y (the fitted faults),  ω_G = Bw u − Ω[:, G] f (the parity residual),
    Ω_G,ii = Ω_ii − ‖L⁻¹ Ω[G, i]‖² (the leverages),

and a suspension R on top (Q_R an orthonormal basis of Bw[R]'s row space, host) is
the Gram form again: M_R = (Q_R Bw[G]ᵀ) L⁻ᵀ, Γ = Q_R Q_Rᵀ − M_R M_Rᵀ = L_R L_Rᵀ,
D_{G∪R} = D_G − ‖L_R⁻¹ (Q_R u − M_R y)‖², dof_{G∪R} = dof_G − rank(L_R). All k × k work
with k the missing or suspended rows (a few): no SVD per trial or per suspension.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array


def cholesky(g: Array, floor: Array, rel: float, scale: Array | None = None):
    """(L, keep): lower-triangular L [..., k, k] with g ≈ L Lᵀ for PSD g [..., k, k];
    a pivot at or below `floor` [...] or `rel` × `scale` [..., k] (default: g's diagonal;
    for a Gram matrix of projected rows, the rows' before projection) is dropped (the row
    is spanned by the earlier ones, to rounding): its column of L is zero, keep False."""
    k = g.shape[-1]
    below = jnp.arange(k).reshape((1,) * (g.ndim - 2) + (k,))
    cols, keeps = [], []
    for j in range(k):
        col = g[..., :, j]
        for c in cols:
            col = col - c * c[..., j : j + 1]
        piv = col[..., j]
        keep = (piv > floor) & (piv > rel * (g[..., j, j] if scale is None else scale[..., j]))
        root = jnp.sqrt(jnp.where(keep, piv, 1.0))
        cols.append(jnp.where(keep[..., None] & (below >= j), col / root[..., None], 0.0))
        keeps.append(keep)
    return jnp.stack(cols, axis=-1), jnp.stack(keeps, axis=-1)


def forward(L: Array, keep: Array, b: Array) -> Array:
    """L⁻¹ b for b [..., k, t] (dropped rows zero)."""
    ys = []
    for j in range(L.shape[-1]):
        v = b[..., j, :]
        for i, y in enumerate(ys):
            v = v - L[..., j, i, None] * y
        ok = keep[..., j, None]
        ys.append(jnp.where(ok, v / jnp.where(ok, L[..., j, j, None], 1.0), 0.0))
    return jnp.stack(ys, axis=-2)


def backward(L: Array, keep: Array, y: Array) -> Array:
    """L⁻ᵀ y for y [..., k] (dropped rows zero)."""
    k = L.shape[-1]
    fs = [None] * k
    for j in reversed(range(k)):
        v = y[..., j]
        for i in range(j + 1, k):
            v = v - L[..., i, j] * fs[i]
        fs[j] = jnp.where(keep[..., j], v / jnp.where(keep[..., j], L[..., j, j], 1.0), 0.0)
    return jnp.stack(fs, axis=-1)


def project(gram: Array, c: Array, floor, rel: float, scale=None) -> tuple[Array, Array]:
    """(‖P c‖², rank) for rows with Gram matrix `gram` [..., k, k] and inner products
    `c` [..., k] with a vector: the squared norm of its projection on their span."""
    L, keep = cholesky(gram, floor, rel, scale)
    y = forward(L, keep, c[..., None])[..., 0]
    return jnp.sum(y**2, axis=-1), jnp.sum(keep, axis=-1).astype(jnp.int32)


class Removed:
    """One block's missing rows G, removed from each trial's parity space."""

    def __init__(self, rows: Array, gram: Array, gone: Array, bu: Array, tol: Array, rel: float):
        """rows = Ω[G, :] [B, km, M+1] (the pad column M zero); gram = Ω[G, G] [B, km, km];
        gone [B, km] (padded with M); bu = Bw[G] u [B, km]; tol [B]: the rank tolerance on
        a row's norm."""
        hi = rows.dtype
        self.rows = rows
        self.L, self.keep = cholesky(gram, tol.astype(hi) ** 2, rel)
        self.y = forward(self.L, self.keep, bu.astype(hi)[..., None])[..., 0]  # [B, km]
        self.f = backward(self.L, self.keep, self.y)
        self.rank = jnp.sum(self.keep, axis=-1).astype(jnp.int32)
        self.explained = jnp.sum(self.y**2, axis=-1)  # ‖P_G u‖²
        self.gone = gone

    def omega(self, omega_full: Array) -> Array:
        """The parity residual Bw u [B, M] with the missing rows removed."""
        corr = jnp.einsum("bjm,bj->bm", self.rows[..., :-1], self.f)
        return (omega_full.astype(corr.dtype) - corr).astype(omega_full.dtype)

    def leverage(self, lev: Array) -> Array:
        """Leverages [B, M] with the missing rows removed (zero on them)."""
        z = forward(self.L, self.keep, self.rows[..., :-1])
        out = lev.astype(z.dtype) - jnp.sum(z**2, axis=-2)
        return jnp.where(self.mask(lev.shape[-1]), 0.0, out).astype(lev.dtype)

    def mask(self, m: int) -> Array:
        """[B, M] True on each trial's missing rows."""
        return jnp.any(
            self.gone[:, :, None] == jnp.arange(m, dtype=self.gone.dtype)[None, None], axis=1
        )

    def under(self, gram: Array, cross: Array, c: Array, floor, rel: float):
        """(‖P u‖², rank) [B, n_masks] of each suspension's rows R projected off the
        missing ones: gram [B, n_masks, k, k] and `c` [B, n_masks, k] their Gram matrix
        and inner products with u, `cross` [B, n_masks, k, km] with the missing rows."""
        m = jnp.swapaxes(
            forward(self.L[:, None], self.keep[:, None], jnp.swapaxes(cross, -1, -2)), -1, -2
        )
        c = c.astype(m.dtype) - jnp.einsum("bnkj,bj->bnk", m, self.y)
        gram = gram.astype(m.dtype)
        scale = jnp.diagonal(gram, axis1=-2, axis2=-1)
        return project(gram - m @ jnp.swapaxes(m, -1, -2), c, floor, rel, scale)
