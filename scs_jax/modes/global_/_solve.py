"""The global mode's two paths: the per-trial fit (masks as row weights) and the
shared factorization (deletion formula), as pure kernels and host float64 algebra."""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from ...model import cast
from ._rows import _initial, _jacobian, _rows, _system
from ._rows import trial as _trial_system

# --- statistics under suspensions --------------------------------------------------


class _Fit(NamedTuple):
    """One trial's factorization (general path; arrays of one trial)."""

    u: Array  # [M] whitened parity vector: D = ‖u‖²
    bw: Array  # [M, M] rows of the whitened parity basis (zero columns beyond dof)
    dof: Array
    conflict: Array  # exact rows contradict each other (D = inf)
    x: Array  # [N] estimate
    residual: Array  # [M] normalized residuals
    exact_only: Array  # parity directions without noise (the deletion formula needs 0)


def _stats(fit: _Fit, table: Array):
    """(reject, D, dof, threshold) of one fit."""
    d = jnp.where(fit.conflict, jnp.inf, fit.u @ fit.u)
    thr = table[jnp.clip(fit.dof - 1, 0, table.shape[0] - 1), 0]
    # NaN never passes as consistent.
    reject = fit.conflict | ((fit.dof >= 1) & ~(d <= thr))
    return reject, d, fit.dof, thr


# --- the general per-trial path ----------------------------------------------------


def _fit_general(J, r, s, mag, x, eps) -> _Fit:
    m, n = J.shape
    valid = jnp.isfinite(r) & jnp.isfinite(s) & (s >= 0) & jnp.all(jnp.isfinite(J), axis=1)
    r = jnp.where(valid, r, 0.0)
    s = jnp.where(valid, s, 0.0)
    J = jnp.where(valid[:, None], J, 0.0)
    noisy = valid & (s > 0)
    exact = valid & (s == 0)
    rownorm = jnp.max(jnp.abs(J), axis=1)
    # Noisy rows whitened; exact rows brought to the noisy rows' typical size (their
    # scale is arbitrary, but a mismatch of many orders would blur the SVD's rank).
    white = jnp.where(noisy, 1.0 / jnp.sqrt(jnp.where(noisy, s, 1.0)), 0.0)
    typical = jnp.exp(
        jnp.sum(
            jnp.where(
                noisy & (rownorm > 0),
                jnp.log(jnp.where(noisy & (rownorm > 0), white * rownorm, 1.0)),
                0.0,
            )
        )
        / jnp.maximum(jnp.sum(noisy & (rownorm > 0)), 1).astype(J.dtype)
    )
    rho = jnp.where(
        noisy,
        white,
        jnp.where(exact & (rownorm > 0), typical / jnp.where(rownorm > 0, rownorm, 1.0), 0.0),
    )
    jt = rho[:, None] * J
    colnorm = jnp.sqrt(jnp.sum(jt**2, axis=0))
    gam = jnp.where(colnorm > 0, 1.0 / jnp.where(colnorm > 0, colnorm, 1.0), 1.0)
    jh = jt * gam[None, :]
    rt = rho * r
    U, S, Wt = jnp.linalg.svd(jh, full_matrices=True)
    Sm = jnp.zeros((m,), J.dtype).at[: min(m, n)].set(S[: min(m, n)])
    tol = max(m, n) * eps * jnp.maximum(S[0], 1e-30)
    in_range = Sm > tol
    up = U * (~in_range).astype(J.dtype)[None, :]
    noisy_f = noisy.astype(J.dtype)
    C = up.T @ (noisy_f[:, None] * up)
    lam, Q = jnp.linalg.eigh(C)
    pos = lam > m * eps * jnp.maximum(jnp.max(lam), 1.0)
    bw = up @ (Q * jnp.where(pos, 1.0 / jnp.sqrt(jnp.where(pos, lam, 1.0)), 0.0)[None, :])
    e = up @ (Q * (~pos).astype(J.dtype)[None, :])
    u = bw.T @ rt
    c = e.T @ rt
    ctol = 1e3 * eps * jnp.maximum(jnp.max(rho * mag), 1e-30)
    conflict = jnp.sqrt(c @ c) > ctol
    omega = bw @ u
    fitted = noisy_f * omega
    sinv = jnp.where(in_range[:n], 1.0 / jnp.where(in_range[:n], S, 1.0), 0.0)
    delta = -(Wt.T @ (sinv * (U[:, :n].T @ (rt - fitted))))
    wr = Wt * in_range[:n, None].astype(J.dtype)
    observable = jnp.sum(wr**2, axis=0) > 1 - 1e-3
    x_hat = jnp.where(observable, x + gam * delta, jnp.nan)
    leverage = jnp.sum(bw**2, axis=1)
    resid = jnp.where(
        noisy & (leverage > tol), omega / jnp.sqrt(jnp.where(leverage > tol, leverage, 1.0)), 0.0
    )
    dof = jnp.sum(pos).astype(jnp.int32)
    # Parity directions of the valid rows (a missing reading's row is a trivial one, in
    # no noisy direction and in none of D) less the noisy ones: those only exact rows see.
    exact_only = jnp.sum(valid).astype(jnp.int32) - jnp.sum(in_range).astype(jnp.int32) - dof
    return _Fit(u, bw, dof, conflict, x_hat, resid, exact_only)


def _deleted(fit: _Fit, rows: Array, eps) -> tuple[Array, Array]:
    """(D, dof) [n_masks] under each mask of `rows` [n_masks, k] (padded with M) by the
    deletion formula, from one trial's fit: D_R = D − ‖P_R u‖², P_R the projector on the
    row space of Bw[R] (k × M, an SVD of k rows), dof_R = dof − rank(Bw[R]), as the shared
    path does for all trials at once. Exact (at the fit's linearization) where the fit has
    no exact-only parity direction (`fit.exact_only` = 0)."""
    bw = jnp.concatenate([fit.bw, jnp.zeros((1, fit.bw.shape[1]), fit.bw.dtype)])
    tol = 1e3 * eps * jnp.sqrt(jnp.max(jnp.sum(fit.bw**2, axis=1)))
    d = jnp.where(fit.conflict, jnp.inf, fit.u @ fit.u)

    def one(removed):
        _, sv, vt = jnp.linalg.svd(bw[removed], full_matrices=False)
        keep = sv > tol
        proj = (vt * keep[:, None].astype(vt.dtype)) @ fit.u
        return jnp.maximum(d - proj @ proj, 0.0), fit.dof - jnp.sum(keep).astype(jnp.int32)

    return jax.vmap(one)(rows)


def _general(model, asm, sys, z, params, iterations, eps, rows, relinearize=0, deletion=False):
    """Gauss–Newton to the unsuspended fit; under each mask of `rows` [n_masks, k]:
    `deletion`, the deletion formula from that fit (`_deleted`: no factorization per
    mask); otherwise the fit again at that linearization with the mask's rows removed
    (masks as row weights: exact whatever the exact rows, missing readings and
    exact-only redundancies), after `relinearize` Gauss–Newton steps of its own from the
    unsuspended fit (0: none)."""
    m = _trial_system(asm, model.sensor_sigma, params)
    x = _initial(m, sys, z)
    for step in range(iterations + 1):
        r, s, mag = _rows(m, sys, x, z)
        J = _jacobian(m, sys, x, z)
        fit = _fit_general(J, r, s, mag, x, eps)
        if step < iterations:
            x = jnp.where(jnp.isfinite(fit.x), fit.x, x)
    if rows is None:
        return fit, None
    if deletion:
        return fit, _deleted(fit, rows, eps)

    def under(removed):
        off = jnp.zeros((r.shape[0] + 1,), bool).at[removed].set(True)[:-1]
        xk, rk, sk, mk, Jk = x, r, s, mag, J
        for _ in range(relinearize):
            step = _fit_general(Jk, jnp.where(off, jnp.nan, rk), sk, mk, xk, eps)
            xk = jnp.where(jnp.isfinite(step.x), step.x, xk)
            rk, sk, mk = _rows(m, sys, xk, z)
            Jk = _jacobian(m, sys, xk, z)
        return _fit_general(Jk, jnp.where(off, jnp.nan, rk), sk, mk, xk, eps)

    return fit, jax.vmap(under)(rows)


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


def _outputs(fit: _Fit, masked, table):
    """Detection arrays, or consistency under each mask; `masked` is a `_Fit` per mask
    (re-solved) or their (D, dof) by the deletion formula, whose trials are "ok" only
    without exact-only parity directions (the others are re-solved)."""
    ok = jnp.ones((), bool)
    if isinstance(masked, _Fit):
        rej, d, dof, _ = jax.vmap(lambda f: _stats(f, table))(masked)
        return {"consistent": ~rej, "masked": d, "masked_dof": dof, "ok": ok}
    if masked is not None:
        d, dof = masked
        thr = table[jnp.clip(dof - 1, 0, table.shape[0] - 1), 0]
        reject = (dof >= 1) & ~(d <= thr)
        return {"consistent": ~reject, "masked": d, "masked_dof": dof, "ok": fit.exact_only == 0}
    reject, d, dof, thr = _stats(fit, table)
    return {
        "reject": reject,
        "statistic": d,
        "dof": dof,
        "threshold": thr,
        "estimate": fit.x,
        "residual": fit.residual,
        "ok": ok,
    }


@eqx.filter_jit
def _general_kernel(
    model, asm, iterations, relinearize, eps, deletion, readings, params, rows, table
):
    model, params = cast(model, readings.dtype), cast(params, readings.dtype)
    sys = _system(model)

    def trial(z, p):
        fits = _general(model, asm, sys, z, p, iterations, eps, rows, relinearize, deletion)
        return _outputs(*fits, table)

    return jax.vmap(trial)(readings, params)


@eqx.filter_jit
def _reference(model, asm, z, params):
    model, params = cast(model, z.dtype), cast(params, z.dtype)
    sys = _system(model)
    m = _trial_system(asm, model.sensor_sigma, params)
    x = _initial(m, sys, z)
    r, s, _ = _rows(m, sys, x, z)
    return x, _jacobian(m, sys, x, z), s
