"""The global mode's general path: each trial its own Gauss–Newton fit and
factorization, every suspension by the deletion formula from it (or re-solved, masks as
row weights), as pure kernels."""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from ...model import cast
from ._reduced import deleted, full_step, reduce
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
    rho: Array  # [M] row scales (u = bwᵀ (rho r))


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
    return _Fit(u, bw, dof, conflict, x_hat, resid, exact_only, rho)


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


def _general(
    model, asm, sys, z, params, iterations, eps, rows, relinearize=0, deletion=False, elim=None
):
    """Gauss–Newton to the unsuspended fit; under each mask of `rows` [n_masks, k]:
    `deletion`, the deletion formula from that fit (`_deleted`: no factorization per
    mask); otherwise the fit again at that linearization with the mask's rows removed
    (masks as row weights: exact whatever the exact rows, missing readings and
    exact-only redundancies), after `relinearize` Gauss–Newton steps of its own from the
    unsuspended fit (0: none). `elim`: exact intermediate nodes eliminated (`_reduced`;
    detection and the deletion formula), the fit returned in full rows and nodes."""
    m = _trial_system(asm, model.sensor_sigma, params)
    x = _initial(m, sys, z)
    if elim is not None and (rows is None or deletion):
        return _general_reduced(m, sys, z, x, iterations, eps, rows, elim)

    def step(_, x):
        r, s, mag = _rows(m, sys, x, z)
        fit = _fit_general(_jacobian(m, sys, x, z), r, s, mag, x, eps)
        return jnp.where(jnp.isfinite(fit.x), fit.x, x)

    # A loop, not unrolled: the kernel compiles one step whatever `iterations`.
    x = jax.lax.fori_loop(0, iterations, step, x)
    r, s, mag = _rows(m, sys, x, z)
    J = _jacobian(m, sys, x, z)
    fit = _fit_general(J, r, s, mag, x, eps)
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


def _general_reduced(m, sys, z, x, iterations, eps, rows, elim):
    """`_general` on the reduced system (`_reduced`): (fit in full rows and nodes,
    (D, dof) per mask or None)."""
    K, R, T = (np.asarray(a, np.int64) for a in (elim.keep, elim.rest, elim.targets))

    def fit_at(x):
        r, s, mag = _rows(m, sys, x, z)
        red = reduce(_jacobian(m, sys, x, z), r, elim)
        fit = _fit_general(red.J, red.r, s[R], mag[R], x[K], eps)
        dx = jnp.where(jnp.isfinite(fit.x), fit.x - x[K], 0.0)
        return fit, red, full_step(x, dx, red, elim)

    x = jax.lax.fori_loop(0, iterations, lambda _, x: fit_at(x)[2], x)
    fit, red, x_new = fit_at(x)
    # An eliminated node is observable where every kept node it moves with is.
    seen = jnp.isfinite(fit.x)
    seen_t = jnp.all(seen[None, :] | (red.A == 0), axis=1)
    observable = jnp.zeros(x.shape, bool).at[K].set(seen).at[T].set(seen_t)
    resid = jnp.zeros((sys.n_rows,), x.dtype).at[R].set(fit.residual)
    full = fit._replace(x=jnp.where(observable, x_new, jnp.nan), residual=resid)
    if rows is None:
        return full, None
    return full, deleted(fit, fit.rho, red, jnp.asarray(elim.column)[rows], eps)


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
    model, asm, iterations, relinearize, eps, deletion, elim, readings, params, rows, table
):
    model, params = cast(model, readings.dtype), cast(params, readings.dtype)
    sys = _system(model)

    def trial(z, p):
        fits = _general(model, asm, sys, z, p, iterations, eps, rows, relinearize, deletion, elim)
        return _outputs(*fits, table)

    return jax.vmap(trial)(readings, params)
