"""Trials whose variances are their own (no other trial of the call shares them: a
variance that depends on an estimate a missing reading left free, a sensor σ per
trial): the shared parity basis B0 [M, p] of a constant Jacobian factored per trial in
the kernel, C = B0ᵀ diag(s̃) B0 = L Lᵀ, Bw = B0 L⁻ᵀ, in float64 where JAX has it.
Suspensions and missing rows by the Gram form of the deletion formula (`_missing`)."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from ._missing import Removed, project
from ._solve import _consistency, _detection, _reweigh


@eqx.filter_jit
def _apply_own(basis, r, s, x0, table, reweigh=None, gone=None, rows=None):
    """As `_solve._apply`, each trial factored on its own: basis = (rho, gam, pinv, b0)
    (rho and b0 in the Gram dtype); `rows` [n_masks, k] the rows each mask removes
    (padded with M), or None for detection. Also returns "ok" [B]: C was positive
    definite (else the general path takes the trial)."""
    rho, gam, pinv, b0 = basis
    hi, dtype = b0.dtype, r.dtype
    eps = jnp.finfo(dtype).eps
    rel = 1e3 * float(jnp.finfo(hi).eps)
    m, p = b0.shape
    st = rho[None, :] ** 2 * jnp.maximum(s.astype(hi), 0.0)  # [B, M]
    C = jnp.einsum("mp,bm,mq->bpq", b0, st, b0)
    L = jnp.linalg.cholesky(C)
    ok = jnp.all(jnp.isfinite(L), axis=(1, 2)) & jnp.all(s >= 0, axis=1)
    eye = jnp.eye(p, dtype=hi)[None]
    L = jnp.where(ok[:, None, None], L, eye)
    Li = jax.scipy.linalg.solve_triangular(L, jnp.broadcast_to(eye, L.shape), lower=True)
    bw = jnp.einsum("mq,bpq->bmp", b0, Li)  # [B, M, p] = B0 L⁻ᵀ
    bwp = jnp.concatenate([bw, jnp.zeros((bw.shape[0], 1, p), hi)], axis=1)  # pad row M
    rt = rho[None, :] * r.astype(hi)
    u = jnp.einsum("bmp,bm->bp", bw, rt)
    omega = jnp.einsum("bmp,bp->bm", bwp, u)  # [B, M+1]
    lev = jnp.sum(bw**2, axis=-1)
    tol = 1e3 * eps * jnp.sqrt(jnp.max(lev, axis=-1))
    d = jnp.sum(u**2, axis=-1)
    dof = jnp.full(r.shape[:1], p, jnp.int32)
    removed = bg = None
    if gone is not None:
        bg = jnp.take_along_axis(bwp, gone[:, :, None], axis=1)  # [B, km, p]
        rows_g = jnp.einsum("bjp,bmp->bjm", bg, bwp)
        gram = jnp.take_along_axis(rows_g, gone[:, None, :], axis=2)
        bu = jnp.take_along_axis(omega, gone, axis=1)
        removed = Removed(rows_g, gram, gone, bu, tol, rel)
        d = jnp.maximum(d - removed.explained, 0.0)
        dof = dof - removed.rank
    if rows is not None:
        br = bwp[:, rows]  # [B, n_masks, k, p]
        gram = jnp.einsum("bnkp,bnjp->bnkj", br, br)
        c = omega[:, rows]
        floor = tol[:, None] ** 2
        if removed is None:
            off, rank = project(gram, c, floor, rel)
        else:
            cross = jnp.einsum("bnkp,bjp->bnkj", br, bg)
            off, rank = removed.under(gram, cross, c, floor, rel)
        dm = jnp.maximum(d[:, None] - off, 0.0).astype(dtype)
        return _consistency(dm, dof[:, None] - rank, table) | {"ok": ok}
    out = _detection(
        d.astype(dtype),
        dof,
        omega[:, :m].astype(dtype),
        lev.astype(dtype),
        tol.astype(dtype),
        rt.astype(dtype),
        st.astype(dtype),
        x0,
        gam,
        pinv,
        removed,
        table,
    )
    if reweigh is not None:
        out["reweighed"] = _reweigh(out["estimate"], x0, *reweigh)
    return out | {"ok": ok}
