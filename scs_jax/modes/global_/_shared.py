"""The global mode's linear path: a Jacobian that does not change between trials,
factored once on the host (`_solve._host_basis`); trials that share their variances
factor once per group on the host, a trial whose variances are its own factors in the
kernel (`_own`), and each trial's missing rows are removed in the kernel (`_missing`)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .._blocks import blocks, padded_size
from ._own import _apply_own
from ._rows import _varies
from ._solve import (
    _DENSE_GROUPS,
    _apply,
    _device,
    _factor,
    _groups,
    _linearize,
    _observable_without,
)


def fast(mode, model, asm, readings, params, idx, basis, rows, table, eps, fields, carry, place):
    """(out, ok, lin) for trials `idx` of a model with a constant Jacobian: result arrays
    by trial (the rows `ok` marks are set), which trials it could represent (the others
    go to the general path) and their settled linearization (x0, r, s, missing rows),
    which isolation reuses."""
    n, dtype = readings.shape[0], readings.dtype
    m = basis.rho.size
    lin = (
        np.zeros((n, model.n_nodes), dtype),
        np.zeros((n, m), dtype),
        np.zeros((n, m), dtype),
        np.zeros((n, m), bool),
    )
    out: dict = {}
    if idx.size == 0:
        return out, np.ones(0, bool), lin
    host = jax.tree.map(np.asarray, (readings, params))  # blocks are cut on the host
    if carry is not None:
        x0, r, s, missing = (a[idx] for a in carry.lin)
    else:
        x0, r, s, missing = _linearized(model, asm, host, idx, basis, mode.chunk, place)
    most = int(missing.sum(axis=1).max())
    km = padded_size(most) if most else 0
    hi = jax.dtypes.canonicalize_dtype(jnp.float64)
    bases = (
        tuple(jnp.asarray(a, dtype) for a in (basis.rho, basis.gam, basis.pinv)),
        (
            jnp.asarray(basis.rho, hi),
            jnp.asarray(basis.gam, dtype),
            jnp.asarray(basis.pinv, dtype),
            jnp.asarray(basis.b0, hi),
        ),
    )
    observable = jnp.asarray(basis.observable)

    sizes: dict = {}  # block size per kind: only grows over the settling rounds

    def solve(sel, s, masks, reweigh):
        """Result arrays [sel.size, ...] and ok [sel.size] for trials `sel` (positions in
        idx) at variances s [sel.size, M]."""
        groups, inv = _groups(s)
        inv = np.asarray(inv)
        own = np.zeros(sel.size, bool)
        if inv.max() + 1 > _DENSE_GROUPS:  # many distinct: the lone ones factor in the kernel
            own = np.bincount(inv)[inv] == 1
        res, ok = {}, np.ones(sel.size, bool)
        for kind in (False, True):
            at = np.flatnonzero(own == kind)
            if not at.size:
                continue
            if not kind:
                groups, inv = _groups(s[at])
                f = _device(_factor(basis.b0, basis.rho, groups, masks, eps, km > 0), dtype)
                inv = np.asarray(inv)
                ok[at] = np.asarray(f.ok)[inv]
            key = (kind, masks is None)
            size = sizes[key] = max(sizes.get(key, 1), min(mode.chunk, padded_size(at.size)))
            for block, take in blocks(np.arange(at.size), size):
                pos = sel[at[take]]
                gone = jnp.asarray(_gone_rows(missing[pos], km)) if km else None
                extra = None
                if reweigh:
                    z, p = place(jax.tree.map(lambda a, t=idx[pos]: a[t], host))
                    extra = (model, asm, z, p, observable)
                st = s[at[take]]
                args = (jnp.asarray(r[pos]), jnp.asarray(st), jnp.asarray(x0[pos]), table)
                if kind:
                    got = _apply_own(bases[1], *args, extra, gone, masks)
                    ok[at[block]] = np.asarray(got.pop("ok"))[: block.size]
                else:
                    got = _apply(f, jnp.asarray(inv[take]), bases[0], *args, extra, gone)
                for key, v in got.items():
                    v = np.asarray(v)[: block.size]
                    if key not in res:
                        res[key] = np.zeros((sel.size, *v.shape[1:]), v.dtype)
                    res[key][at[block]] = v
        return res, ok

    rows_dev = None if rows is None else jnp.asarray(rows)
    everyone = np.arange(idx.size)
    # Iteratively reweighted: variances that depend on x are re-evaluated at the
    # estimate until they settle (the spacecraft's settle at once); each round solves
    # again only the trials whose variances moved. Isolation starts from detection's
    # settled variances.
    settle = _varies(model, fields, "variance") and carry is None
    res, ok = solve(everyone, s, None if settle else rows_dev, settle)
    moving = everyone
    for _ in range(mode.iterations - 1 if settle else 0):
        s_new = np.where(missing[moving], s[moving], res["reweighed"][moving])
        step = ~np.all(np.isclose(s_new, s[moving], rtol=1e-5, atol=0.0), axis=1)
        if not step.any():
            break
        moving = moving[step]
        s[moving] = s_new[step]
        again, ok[moving] = solve(moving, s[moving], None, True)
        for key, v in again.items():
            res[key][moving] = v
    res.pop("reweighed", None)
    if settle and rows is not None:
        res, ok = solve(everyone, s, rows_dev, False)
    if "estimate" in res:
        res["estimate"][:, ~basis.observable] = np.nan
        for i in np.flatnonzero(missing.any(axis=1)):
            res["estimate"][i, ~_observable_without(basis.jh, missing[i], eps)] = np.nan
    _store(out, res, idx, ok, n)
    for a, v in zip(lin, (x0, r, s, missing), strict=True):
        a[idx] = v
    return out, ok, lin


def _linearized(model, asm, host, idx, basis, chunk, place):
    """(x0, r, s, missing) [idx.size, ...] on the host: each trial's initial guess, rows
    and variances there; an undefined row (a missing reading, a relation that returns
    NaN) is removed from its trial's system in the kernel, its residual and variance
    placeholders (the reference trial's variance keeps the groups few)."""
    parts = []
    size = min(chunk, padded_size(idx.size))
    for block, take in blocks(idx, size):
        z, p = place(jax.tree.map(lambda a, take=take: a[take], host))
        x0, r, s = (np.asarray(a)[: block.size] for a in _linearize(model, asm, z, p))
        parts.append((x0, r, s))
    x0, r, s = (np.concatenate(a) for a in zip(*parts, strict=True))
    missing = ~np.isfinite(r) | ~np.isfinite(s)
    if missing.any():
        r = np.where(missing, 0.0, r).astype(r.dtype)
        s = np.where(missing, basis.fill, s).astype(s.dtype)
    return x0, r, s, missing


def _gone_rows(missing: np.ndarray, km: int) -> np.ndarray:
    """[B, km] each trial's missing rows (of `missing` [B, M]), padded with M."""
    order = np.argsort(~missing, axis=1, kind="stable")[:, :km]
    taken = np.take_along_axis(missing, order, axis=1)
    return np.where(taken, order, missing.shape[1]).astype(np.int32)


def _store(out: dict, res: dict, block: np.ndarray, ok: np.ndarray, n: int) -> None:
    for key, val in res.items():
        if key not in out:
            out[key] = np.zeros((n, *val.shape[1:]), val.dtype)
        out[key][block[ok]] = val[ok]
