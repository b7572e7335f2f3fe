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
from ._missing import Removed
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
    fill: np.ndarray  # [M] a missing row's placeholder variance (the reference's)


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
    fill = np.where(valid & (s >= 0), s, 1.0)
    return _Basis(rho, gam, b0, pinv, observable, rank, int((~pos).sum()), jh, fill)


class _Factor(NamedTuple):
    """The factorization for one set of row variances (fast path), per group."""

    T: Array  # [p, M]: u = T (rho r)
    leverage: Array  # [M] Ω_ii = ‖Bw_i‖²
    tol: Array
    ok: Array
    Q: Array | None  # [n_masks, k, p] row-space bases of Bw[R] per mask
    rank: Array | None  # [n_masks]
    dof: Array  # [G] parity dimensions
    # Only where some trial misses rows (else None), in float64 where JAX has it:
    omega: Array | None  # [G, M+1, M+1] Ω = Bw Bwᵀ, a zero row and column for the pad
    h: Array | None  # [G, n_masks, k, M+1] Q_R Bwᵀ
    qkeep: Array | None  # [G, n_masks, k] 1 on Q_R's rows, 0 on its padding


def _factor(b0, rho, s, rows, eps, missing=False) -> _Factor:
    """Cholesky of C = B0ᵀ diag(s̃) B0 for each row of s [G, M] (distinct variances),
    and under each mask the row space of Bw[R] (SVD: rank and an orthonormal basis).
    `missing`: some trial misses rows; also Ω = Bw Bwᵀ and Q_R Bwᵀ, from which the
    kernel removes each trial's missing rows (`_missing`). Host float64: a handful of
    small stacked factorizations, no compile."""
    b0, rho, s = (np.asarray(a, np.float64) for a in (b0, rho, s))
    st = rho**2 * s
    g_count, p = s.shape[0], b0.shape[1]
    dof = np.full(g_count, p, np.int32)
    C = np.matmul(b0.T[None] * st[:, None, :], b0)  # [G, p, p]
    ok = np.all(np.isfinite(C), axis=(1, 2)) & np.all(st >= 0, axis=1)
    C[~ok] = np.eye(p)
    try:  # one stacked factorization; the loop only when some group is not positive definite
        L = np.linalg.cholesky(C)
    except np.linalg.LinAlgError:
        L = np.empty_like(C)
        for g in range(g_count):
            try:
                L[g] = np.linalg.cholesky(C[g])
            except np.linalg.LinAlgError:  # the general path takes it
                L[g], ok[g] = np.eye(p), False
    T = np.linalg.solve(L, np.broadcast_to(b0.T, (g_count, *b0.T.shape)))  # [G, p, M]
    lev = np.sum(T**2, axis=1)
    tol = 1e3 * eps * np.sqrt(np.max(lev, axis=1))
    omega = h = qkeep = q = rank = None
    if missing:
        tp = np.concatenate([T, np.zeros((g_count, p, 1))], axis=2)
        omega = np.matmul(tp.transpose(0, 2, 1), tp)
    if rows is not None:
        bw = np.concatenate([T.transpose(0, 2, 1), np.zeros((g_count, 1, p))], axis=1)
        A = bw[:, np.asarray(rows)]  # [G, n_masks, k, p]
        _, sv, vt = np.linalg.svd(A, full_matrices=False)
        keep = sv > tol[:, None, None]
        q, rank = vt * keep[..., None], keep.sum(-1).astype(np.int32)
        if missing:
            h = np.matmul(q, tp[:, None])
            qkeep = keep.astype(np.float64)
    return _Factor(T, lev, tol, ok, q, rank, dof, omega, h, qkeep)


_SEEN: dict = {}


def _observable_without(jh, missing: np.ndarray, eps: float) -> np.ndarray:
    """[N] nodes the scaled Jacobian `jh` observes without the `missing` rows [M],
    remembered per Jacobian and missing rows (trials and calls share them)."""
    key = (id(jh), missing.tobytes())
    hit = _SEEN.get(key)
    if hit is not None and hit[0] is jh:
        return hit[1]
    value = _pinv(np.where(missing[:, None], 0.0, np.asarray(jh, np.float64)), eps)[1]
    if len(_SEEN) >= 4096:
        _SEEN.pop(next(iter(_SEEN)))
    _SEEN[key] = (jh, value)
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
    """On the device, in the batch's dtype; the Gram arrays for missing rows in float64
    where JAX has it (their rank decisions difference near-equal numbers)."""
    hi = jax.dtypes.canonicalize_dtype(jnp.float64)
    exact = {"omega": hi, "h": hi, "qkeep": hi}
    return _Factor(
        *(
            None
            if a is None
            else jnp.asarray(a, exact.get(name, dtype) if a.dtype.kind == "f" else a.dtype)
            for name, a in zip(_Factor._fields, f, strict=True)
        )
    )


def _by_group(spec: str, stacked: Array, group: Array, x: Array) -> Array:
    """einsum(spec) of each trial's group's array (stacked [G, ...]) with its x [B, ...].
    With few groups every group is applied to every trial as one product and each trial
    keeps its own: dense work instead of per-trial gathers of the group's matrices."""
    ins, out = spec.split("->")
    a, b = ins.split(",")
    if stacked.shape[0] <= _DENSE_GROUPS:
        full = jnp.einsum(f"g{a},b{b}->bg{out}", stacked, x)
        return jnp.take_along_axis(full, group.reshape(-1, *[1] * (full.ndim - 1)), axis=1)[:, 0]
    return jnp.einsum(f"b{a},b{b}->b{out}", stacked[group], x)


@eqx.filter_jit
def _apply(f: _Factor, group, basis, r, s, x0, table, reweigh=None, gone=None):
    """Per trial (fast path): detection arrays, or consistency under each mask.

    Under a mask, D_R = ‖u‖² − ‖Q u‖² (Q orthonormal rows): exact to eps·D, far below
    any threshold for D < 1e4 / eps. `gone` [B, km]: each trial's missing rows (padded
    with M), removed by the deletion formula (`_missing`; their r and s may be any
    finite values). `reweigh` = (model, asm, readings, params, observable): also return
    the row variances at the estimate ("settled"), for variances that depend on x.
    """
    rho, gam, pinv = basis
    dof = f.dof[group]  # [B]
    rt = rho[None, :] * r  # [B, M]
    u = _by_group("pm,m->p", f.T, group, rt)
    d = jnp.sum(u**2, axis=-1)
    removed = None
    if gone is not None:
        # A Gram pivot below this fraction of its diagonal is rounding.
        rel = 1e3 * float(jnp.finfo(f.omega.dtype).eps)
        tp = jnp.concatenate([f.T, jnp.zeros((*f.T.shape[:2], 1), f.T.dtype)], axis=2)
        bu = jnp.einsum("bjp,bp->bj", tp[group[:, None], :, gone], u)
        rows_g = f.omega[group[:, None], gone, :]  # [B, km, M+1]
        gram = jnp.take_along_axis(rows_g, gone[:, None, :], axis=2)
        removed = Removed(rows_g, gram, gone, bu, f.tol[group], rel)
        d = jnp.maximum(d - removed.explained.astype(d.dtype), 0.0)
        dof = dof - removed.rank
    if f.Q is not None:
        proj = _by_group("mkp,p->mk", f.Q, group, u)
        if removed is None:
            dm = jnp.maximum(d[:, None] - jnp.sum(proj**2, axis=-1), 0.0)
            rank = f.rank[group]
        else:  # Q's rows are orthonormal: their Gram matrix is diag(qkeep)
            k = f.qkeep.shape[-1]
            gram = f.qkeep[group][..., None] * jnp.eye(k, dtype=f.qkeep.dtype)[None, None]
            cross = jnp.moveaxis(f.h[group[:, None], :, :, gone], 1, -1)  # [B, n, k, km]
            floor = (1e3 * jnp.finfo(u.dtype).eps) ** 2
            off, rank = removed.under(gram, cross, proj, floor, rel)
            dm = jnp.maximum(d[:, None] - off.astype(d.dtype), 0.0)
        return _consistency(dm, dof[:, None] - rank, table)
    omega = _by_group("pm,p->m", f.T, group, u)
    lev, tol = f.leverage[group], f.tol[group]
    st = rho[None, :] ** 2 * s
    out = _detection(d, dof, omega, lev, tol, rt, st, x0, gam, pinv, removed, table)
    if reweigh is not None:
        out["reweighed"] = _reweigh(out["estimate"], x0, *reweigh)
    return out


def _consistency(dm, dofm, table) -> dict:
    thr = table[jnp.clip(dofm - 1, 0, table.shape[0] - 1), 0]
    return {"consistent": ~((dofm >= 1) & ~(dm <= thr)), "masked": dm, "masked_dof": dofm}


def _detection(d, dof, omega, lev, tol, rt, st, x0, gam, pinv, removed, table) -> dict:
    """Detection arrays from the parity residual ω = Bw u [B, M] and leverages [B, M]."""
    st = jnp.maximum(st, 0.0)
    if removed is not None:
        omega, lev = removed.omega(omega), removed.leverage(lev)
    explained = rt - st * omega
    step = explained @ pinv.T
    if removed is not None:
        # The fitted faults of the missing rows make the rest consistent (in J's range).
        pp = jnp.concatenate([pinv, jnp.zeros((pinv.shape[0], 1), pinv.dtype)], axis=1)
        faults = removed.f.astype(explained.dtype)
        step = step - jnp.einsum("bj,bjn->bn", faults, pp.T[removed.gone])
    x = x0 - gam[None, :] * step
    safe = (st > 0) & (lev > tol[:, None])
    resid = jnp.where(safe, omega / jnp.sqrt(jnp.where(safe, lev, 1.0)), 0.0)
    thr = table[jnp.clip(dof - 1, 0, table.shape[0] - 1), 0]
    return {
        "reject": (dof >= 1) & ~(d <= thr),
        "statistic": d,
        "dof": dof.astype(jnp.int32),
        "threshold": thr,
        "estimate": x,
        "residual": resid,
    }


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
        # The update from x0 is exact for a constant Jacobian, so any finite x0 will do:
        # a node a missing reading leaves without a guess starts at 0, and the relations
        # that read it keep their rows. A row still undefined (a missing reading) is
        # removed from the trial's system.
        x0 = _initial(m, sys, z)
        x0 = jnp.where(jnp.isfinite(x0), x0, 0.0)
        r, s, _ = _rows(m, sys, x0, z)
        return x0, r, s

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
