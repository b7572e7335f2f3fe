"""The global mode's shared factorization: a Jacobian that does not change between
trials factored once on the host (float64), trials grouped by their variances and
missing rows, every suspension by the deletion formula."""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from ...model import cast
from .._blocks import padded_size
from ._rows import _initial, _jacobian, _rows, _system
from ._rows import trial as _trial_system

# --- the fast path: a Jacobian that does not change between trials ---------------


class _Basis(NamedTuple):
    """Host float64 factorization of a constant Jacobian (arrays cast to the batch's dtype)."""

    rho: np.ndarray  # [M] row scales
    gam: np.ndarray  # [N] column scales
    b0: np.ndarray  # [M, p] parity basis, whitened at the reference variances
    pinv: np.ndarray  # [N, M] pseudo-inverse of the scaled Jacobian
    observable: np.ndarray  # [N] bool
    rank: int
    exact_only: int  # parity directions without noise at the reference (0: fast path ok)
    jh: np.ndarray  # [M, N] the scaled Jacobian (rows rho, columns gam)


_BASES: dict = {}


def _cached_basis(J: np.ndarray, s: np.ndarray, eps: float) -> _Basis:
    """`_host_basis`, remembered for the last few (J, s) (a Monte Carlo calls it per chunk)."""
    key = (J.tobytes(), s.tobytes(), J.shape, eps)
    if key not in _BASES:
        if len(_BASES) >= 8:
            _BASES.pop(next(iter(_BASES)))
        _BASES[key] = _host_basis(J, s, eps)
    return _BASES[key]


def _host_basis(J: np.ndarray, s: np.ndarray, eps: float) -> _Basis:
    m, n = J.shape
    valid = np.isfinite(s) & np.all(np.isfinite(J), axis=1)
    J = np.where(valid[:, None], J, 0.0)
    s = np.where(valid, s, 0.0)
    noisy = valid & (s > 0)
    rownorm = np.max(np.abs(J), axis=1)
    white = np.where(noisy, 1 / np.sqrt(np.where(noisy, s, 1)), 0.0)
    sized = noisy & (rownorm > 0)
    typical = float(np.exp(np.mean(np.log(white[sized] * rownorm[sized])))) if sized.any() else 1.0
    rho = np.where(
        noisy, white, np.where(rownorm > 0, typical / np.where(rownorm > 0, rownorm, 1), 0)
    )
    jt = rho[:, None] * J
    colnorm = np.sqrt((jt**2).sum(0))
    gam = np.where(colnorm > 0, 1 / np.where(colnorm > 0, colnorm, 1), 1.0)
    jh = jt * gam
    U, S, Wt = np.linalg.svd(jh, full_matrices=True)
    tol = max(m, n) * eps * max(S[0] if S.size else 0.0, 1e-300)
    rank = int(np.sum(S > tol))
    V = U[:, rank:]
    C0 = V.T @ (noisy[:, None] * V)
    lam, Q = np.linalg.eigh(C0) if V.shape[1] else (np.zeros(0), np.zeros((0, 0)))
    pos = lam > m * eps * max(lam.max() if lam.size else 0.0, 1.0)
    b0 = V @ (Q[:, pos] / np.sqrt(lam[pos]))
    sinv = 1 / S[:rank]
    pinv = Wt[:rank].T @ (sinv[:, None] * U[:, :rank].T)
    observable = (Wt[:rank] ** 2).sum(0) > 1 - 1e-3
    return _Basis(rho, gam, b0, pinv, observable, rank, int((~pos).sum()), jh)


class _Factor(NamedTuple):
    """The factorization for one set of row variances (fast path), per group."""

    T: Array  # [p, M]: u = T (rho r)
    leverage: Array  # [M] Ω_ii = ‖Bw_i‖²
    tol: Array
    ok: Array
    Q: Array | None  # [n_masks, k, p] row-space bases of Bw[R] per mask
    rank: Array | None  # [n_masks]
    dof: Array  # [G] parity dimensions (p, less what a group's missing rows take)
    # Only where some group misses rows (else None: the basis's, shared by all):
    pinv: Array | None  # [G, N, M] pseudo-inverse of the scaled Jacobian without them
    observable: Array | None  # [G, N]


def _factor(b0, rho, s, rows, eps, jh=None) -> _Factor:
    """Cholesky of C = B0ᵀ diag(s̃) B0 for each row of s [G, M] (distinct variances),
    and under each mask the row space of Bw[R] (SVD: rank and an orthonormal basis).
    A negative variance marks a missing row (a NaN reading): that group's parity basis
    is the part of B0 orthogonal to those rows (they carry no weight), its dof drops
    by their rank, and its estimate takes the pseudo-inverse of `jh` (the scaled
    Jacobian) without them. Host float64: a handful of small stacked factorizations,
    no compile."""
    b0, rho, s = (np.asarray(a, np.float64) for a in (b0, rho, s))
    missing = s < 0
    st = rho**2 * np.where(missing, 0.0, s)
    g_count, p = s.shape[0], b0.shape[1]
    bases = np.broadcast_to(b0, (g_count, *b0.shape)).copy()  # [G, M, p]
    dof = np.full(g_count, p, np.int32)
    pinv = observable = None
    if missing.any():
        pinv = np.empty((g_count, jh.shape[1], jh.shape[0]))
        observable = np.empty((g_count, jh.shape[1]), bool)
        for g in range(g_count):
            null, pinv[g], observable[g] = _without(b0, jh, missing[g], eps)
            if null is not None:
                bases[g] = np.concatenate(
                    [b0 @ null, np.zeros((b0.shape[0], p - null.shape[1]))], axis=1
                )
                bases[g][missing[g]] = 0.0
                dof[g] = null.shape[1]
    # dof is each group's: its basis has zero columns beyond (they add nothing to C).
    live = np.arange(p)[None, :] < dof[:, None]  # [G, p]
    C = np.einsum("gmp,gm,gmq->gpq", bases, st, bases)
    ok = np.all(np.isfinite(C), axis=(1, 2)) & np.all(st >= 0, axis=1)
    eye = np.eye(p)
    L = np.empty_like(C)
    for g in range(g_count):
        c = np.where(live[g][:, None] & live[g][None, :], C[g], eye)
        try:
            L[g] = np.linalg.cholesky(c if ok[g] else eye)
        except np.linalg.LinAlgError:  # not positive definite: the general path takes it
            L[g], ok[g] = eye, False
    T = np.linalg.solve(L, bases.transpose(0, 2, 1)) * live[:, :, None]  # [G, p, M]
    lev = np.sum(T**2, axis=1)
    tol = 1e3 * eps * np.sqrt(np.max(lev, axis=1))
    if rows is None:
        return _Factor(T, lev, tol, ok, None, None, dof, pinv, observable)
    bw = np.concatenate([T.transpose(0, 2, 1), np.zeros((T.shape[0], 1, T.shape[1]))], axis=1)
    A = bw[:, np.asarray(rows)]  # [G, n_masks, k, p]
    _, sv, vt = np.linalg.svd(A, full_matrices=False)
    keep = sv > tol[:, None, None]
    q, rank = vt * keep[..., None], keep.sum(-1).astype(np.int32)
    return _Factor(T, lev, tol, ok, q, rank, dof, pinv, observable)


_WITHOUT: dict = {}


def _without(b0, jh, missing: np.ndarray, eps: float):
    """(null basis [p, p'] of B0's missing rows, or None when none is missing; the
    scaled Jacobian's pseudo-inverse and observable nodes without them), remembered per
    basis and missing rows: groups share them, and so do the settling rounds."""
    key = (id(b0), missing.tobytes())
    hit = _WITHOUT.get(key)
    if hit is not None and hit[0] is b0:
        return hit[1]
    null = None
    gone = np.flatnonzero(missing)
    if gone.size:
        _, sv, vt = np.linalg.svd(b0[gone], full_matrices=True)
        rank = int(np.sum(sv > 1e3 * eps * max(np.abs(b0).max(), 1e-300)))
        null = vt[rank:].T
    js = np.where(missing[:, None], 0.0, np.asarray(jh, np.float64))
    value = (null, *_pinv(js, eps))
    if len(_WITHOUT) >= 4096:
        _WITHOUT.pop(next(iter(_WITHOUT)))
    _WITHOUT[key] = (b0, value)
    return value


def _pinv(jh: np.ndarray, eps: float) -> tuple[np.ndarray, np.ndarray]:
    """(pseudo-inverse [N, M], observable [N]) of a scaled Jacobian, as `_host_basis`."""
    m, n = jh.shape
    U, S, Wt = np.linalg.svd(jh, full_matrices=True)
    tol = max(m, n) * eps * max(S[0] if S.size else 0.0, 1e-300)
    rank = int(np.sum(S > tol))
    pinv = Wt[:rank].T @ ((1 / S[:rank])[:, None] * U[:, :rank].T)
    return pinv, (Wt[:rank] ** 2).sum(0) > 1 - 1e-3


def _device(f: _Factor, dtype) -> _Factor:
    return jax.tree.map(lambda a: jnp.asarray(a, dtype if a.dtype.kind == "f" else a.dtype), f)


@eqx.filter_jit
def _apply(f: _Factor, group, basis, r, s, x0, table, reweigh=None):
    """Per trial (fast path): detection arrays, or consistency under each mask.

    With few groups (distinct variance vectors) every group is applied to every trial as
    one matrix product and each trial keeps its own: dense work instead of per-trial
    gathers of [p, M] and [n_masks, k, p] matrices. Under a mask, D_R = ‖u‖² − ‖Q u‖²
    (Q orthonormal rows): exact to eps·D, far below any threshold for D < 1e4 / eps.
    `reweigh` = (model, asm, readings, params, observable): also return the row variances
    at the estimate ("settled"), for variances that depend on x.
    """
    rho, gam, pinv = basis
    g_count = f.T.shape[0]
    dof = f.dof[group]  # [B]
    rt = rho[None, :] * r  # [B, M]
    if g_count <= _DENSE_GROUPS:
        u = jnp.take_along_axis(jnp.einsum("gpm,bm->bgp", f.T, rt), group[:, None, None], axis=1)[
            :, 0
        ]
    else:
        u = jnp.einsum("bpm,bm->bp", f.T[group], rt)
    d = jnp.sum(u**2, axis=-1)
    if f.Q is not None:
        if g_count <= _DENSE_GROUPS:
            proj = jnp.einsum("gmkp,bp->bgmk", f.Q, u)
            proj = jnp.take_along_axis(proj, group[:, None, None, None], axis=1)[:, 0]
        else:
            proj = jnp.einsum("bmkp,bp->bmk", f.Q[group], u)
        dm = jnp.maximum(d[:, None] - jnp.sum(proj**2, axis=-1), 0.0)
        dofm = dof[:, None] - f.rank[group]
        thr = table[jnp.clip(dofm - 1, 0, table.shape[0] - 1), 0]
        return {"consistent": ~((dofm >= 1) & ~(dm <= thr)), "masked": dm, "masked_dof": dofm}
    if g_count <= _DENSE_GROUPS:
        omega = jnp.take_along_axis(
            jnp.einsum("gpm,bp->bgm", f.T, u), group[:, None, None], axis=1
        )[:, 0]
    else:
        omega = jnp.einsum("bpm,bp->bm", f.T[group], u)
    st = rho[None, :] ** 2 * jnp.maximum(s, 0.0)  # a missing row (s < 0) has no weight
    explained = rt - st * omega
    if f.pinv is None:
        x = x0 - gam[None, :] * (explained @ pinv.T)
    else:
        x = x0 - gam[None, :] * jnp.einsum("bm,bnm->bn", explained, f.pinv[group])
    lev, tol = f.leverage[group], f.tol[group][:, None]
    safe = (st > 0) & (lev > tol)
    resid = jnp.where(safe, omega / jnp.sqrt(jnp.where(safe, lev, 1.0)), 0.0)
    thr = table[jnp.clip(dof - 1, 0, table.shape[0] - 1), 0]
    return {
        "reject": (dof >= 1) & ~(d <= thr),
        "statistic": d,
        "dof": dof.astype(jnp.int32),
        "threshold": thr,
        "estimate": x,
        "residual": resid,
    } | ({} if reweigh is None else {"reweighed": _reweigh(x, x0, *reweigh)})


def _reweigh(x, x0, model, asm, readings, params, observable):
    model, params = cast(model, readings.dtype), cast(params, readings.dtype)
    sys = _system(model)
    x = jnp.where(observable[None, :], x, x0)

    def variances(z, p, x):
        return _rows(_trial_system(asm, model.sensor_sigma, p), sys, x, z)[1]

    return jax.vmap(variances)(readings, params, x)


_DENSE_GROUPS = 8
# Groups are padded to a power of two from 2: one and two distinct variance vectors (all
# thrusters on; one off) share one compiled kernel.
_MIN_GROUPS = 2


@eqx.filter_jit
def _linearize(model, asm, readings, params):
    """Per trial: initial guess x0 [N], residuals r [M] and variances s [M] at x0."""
    model, params = cast(model, readings.dtype), cast(params, readings.dtype)
    sys = _system(model)

    def trial(z, p):
        m = _trial_system(asm, model.sensor_sigma, p)
        x0 = _initial(m, sys, z)
        r, s, _ = _rows(m, sys, x0, z)
        # A row undefined here (a missing reading, or a relation of a node a missing
        # reading leaves without a guess) carries no weight, as in the general path; the
        # update from x0 is exact for a constant Jacobian, so any finite x0 will do.
        return jnp.where(jnp.isfinite(x0), x0, 0.0), r, s

    return jax.vmap(trial)(readings, params)


@eqx.filter_jit
def _reference(model, asm, z, params):
    model, params = cast(model, z.dtype), cast(params, z.dtype)
    sys = _system(model)
    m = _trial_system(asm, model.sensor_sigma, params)
    x = _initial(m, sys, z)
    r, s, _ = _rows(m, sys, x, z)
    return x, _jacobian(m, sys, x, z), s


def _groups(s: np.ndarray) -> tuple[Array, Array]:
    """Distinct rows of s [B, M] (padded to a power of two by repetition, so a new count
    rarely recompiles) and each trial's row index. Only the columns that vary are
    compared, each row as one opaque value (np.unique over rows, axis=0, is 100x
    slower here)."""
    s = np.ascontiguousarray(s)
    varying = ~np.all(s == s[:1], axis=0)
    if not varying.any():
        return jnp.asarray(np.repeat(s[:1], _MIN_GROUPS, axis=0)), jnp.zeros(s.shape[:1], jnp.int32)
    v = np.ascontiguousarray(s[:, varying])
    keys = v.view(np.dtype((np.void, v.dtype.itemsize * v.shape[1]))).ravel()
    _, first, inv = np.unique(keys, return_index=True, return_inverse=True)
    groups = s[first]
    inv = inv.reshape(-1).astype(np.int32)
    g = max(_MIN_GROUPS, padded_size(len(groups)))
    groups = np.concatenate([groups, np.repeat(groups[-1:], g - len(groups), axis=0)])
    return jnp.asarray(groups), jnp.asarray(inv)
