"""The global mode: the whole model as one constraint system, one parity-space test.

Unknowns are the node values x [n_nodes]. Rows are residuals that vanish on a
consistent model:

- each component's forward relation (target among its outputs): x_t − f(x_sources),
  variance q (its process noise; a reverse relation restates the same constraint and
  adds nothing);
- each sensor: x_node − z, variance σ².

Per trial the weighted least-squares estimate is found by Gauss–Newton on the
`jax.jacfwd` linearization, and the thesis's parity test (Eqs. 2.3–2.8) is applied to
the whole system: with V a basis of the left null space of the Jacobian J (the parity
space, Vᵀ J = 0), the parity vector π = Vᵀ r has covariance C = Vᵀ diag(s) V, and

    D = πᵀ C⁻¹ π ~ χ²(dof),   dof = rank(C) = rows − rank(J) for noisy rows.

Exact rows (σ = 0 or q = 0) enter with zero variance, never as huge weights: they
shape the parity space and carry no noise. Every reading enters once, so shared
readings and loops are exact by construction.

A suspension removes rows (a component's constraints, a sensor's reading, a group's
members). All candidates come from one factorization per trial by the deletion
formula: with Bw = V L⁻ᵀ (C = L Lᵀ) and u = L⁻¹ π, removing rows R leaves

    D_R = ‖(I − P_R) u‖²,   dof_R = dof − rank(Bw[R]),

P_R the projector on the row space of Bw[R] (k × dof, k small). Nodes left
unobservable by a suspension need no special case. Linear models (J independent of
x and of the call's per-trial parameters, decided from the jaxpr) factor V once per
call on the host in float64, and each trial costs a Cholesky of the small C; other
models, trials with missing readings, and exact-only redundancies (two exact sensors
of one node) take the general per-trial path (an SVD of the scaled Jacobian).
"""

from __future__ import annotations

import functools
from typing import ClassVar, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.extend import core as jcore

from ..consistency import ChiSquare
from ..messages import cast
from ..model import CompiledModel
from ._base import AbstractMode, Detection, NodeStats
from .one_pass import blocks, padded_size, with_params

__all__ = ["GlobalParity", "System", "system"]


class System(NamedTuple):
    """The rows of a model's global system (static, built once per model)."""

    constraints: tuple[tuple[int, int, int, tuple[int, ...]], ...]  # (comp, local, target, srcs)
    sensor_rows: tuple[int, ...]  # node of each sensor row (sensor order)
    row_object: np.ndarray  # [n_rows] object id (components first, then sensors)
    row_names: tuple[str, ...]
    sensed: tuple[tuple[int, tuple[int, ...]], ...]  # initial guess: (node, sensors)
    filled: tuple[tuple[int, int, int, tuple[int, ...]], ...]  # (node, comp, local, srcs)

    @property
    def n_rows(self) -> int:
        return len(self.constraints) + len(self.sensor_rows)


def _system(model: CompiledModel) -> System:
    return _build_system(
        model.relations,
        model.sensor_node,
        model.node_names,
        model.component_names,
        model.sensor_names,
    )


class _Static(NamedTuple):  # the static fields a System is built from
    relations: tuple
    sensor_node: tuple[int, ...]
    node_names: tuple[str, ...]
    component_names: tuple[str, ...]
    sensor_names: tuple[str, ...]


@functools.lru_cache(maxsize=64)
def _build_system(*fields) -> System:
    model = _Static(*fields)
    nodes = model.node_names
    cons, names, obj = [], [], []
    fwd = set()
    for spec in sorted(model.relations, key=lambda s: s.id):
        if spec.forward:
            srcs = tuple(src.node for src in spec.sources)
            cons.append((spec.component, spec.local, spec.target, srcs))
            names.append(spec.label)
            obj.append(spec.component)
            fwd.add(spec.component)
    missing = [n for i, n in enumerate(model.component_names) if i not in fwd]
    if missing:
        raise ValueError(
            f"mode='global': components {missing} offer no forward relation (one whose "
            "target is among the component's outputs); the global mode takes a component's "
            "forward relations as its constraints. Declare the constraint with the output "
            "as its target."
        )
    n_comp = len(model.component_names)
    for i, (s, v) in enumerate(zip(model.sensor_names, model.sensor_node, strict=True)):
        names.append(f"{s} (reads {nodes[v]})")
        obj.append(n_comp + i)
    # Initial guess for Gauss–Newton: sensed nodes from their readings, then any relation
    # (forward or reverse) whose sources are known, breadth first.
    sensed = {}
    for i, v in enumerate(model.sensor_node):
        sensed.setdefault(v, []).append(i)
    known = set(sensed)
    filled = []
    grew = True
    while grew:
        grew = False
        for spec in sorted(model.relations, key=lambda s: s.id):
            srcs = tuple(src.node for src in spec.sources)
            if spec.target not in known and all(u in known for u in srcs):
                filled.append((spec.target, spec.component, spec.local, srcs))
                known.add(spec.target)
                grew = True
    return System(
        tuple(cons),
        tuple(model.sensor_node),
        np.asarray(obj, dtype=np.int64),
        tuple(names),
        tuple((v, tuple(s)) for v, s in sensed.items()),
        tuple(filled),
    )


def system(model: CompiledModel) -> System:
    """The rows of `model`'s global system (row names, the object of each row)."""
    return _system(model)


# --- rows, for one trial ---------------------------------------------------------


def _initial(model, sys: System, z: Array) -> Array:
    """Initial guess [N]: a sensed node's mean finite reading, then relations in
    breadth-first order; 0 where nothing reaches. Built as scalars and stacked once
    (a chain of scatters compiles slowly)."""
    rels = [c.relations() for c in model.components]
    ok = jnp.isfinite(z)
    zf = jnp.where(ok, z, 0.0)
    val = {}
    for v, sensors in sys.sensed:
        idx = np.asarray(sensors)
        n = jnp.sum(ok[idx]).astype(z.dtype)
        val[v] = jnp.where(n > 0, jnp.sum(zf[idx]) / jnp.maximum(n, 1.0), 0.0)
    for v, ci, li, srcs in sys.filled:
        f = rels[ci][li].fn(*(val[u] for u in srcs))
        val[v] = jnp.where(jnp.isfinite(f), f, 0.0)
    zero = jnp.zeros((), z.dtype)
    return jnp.stack([jnp.asarray(val.get(v, zero), z.dtype) for v in range(model.n_nodes)])


def _rows(model, sys: System, x: Array, z: Array):
    """Residuals r [M], variances s [M], magnitudes [M] (for rounding tolerances)."""
    rels = [c.relations() for c in model.components]
    r, s, mag = [], [], []
    for ci, li, t, srcs in sys.constraints:
        rel = rels[ci][li]
        xs = [x[u] for u in srcs]
        f = rel.fn(*xs)
        q = rel.q(*xs) if callable(rel.q) else rel.q
        r.append(x[t] - f)
        s.append(jnp.asarray(q, x.dtype))
        mag.append(jnp.abs(x[t]) + jnp.abs(f))
    if sys.sensor_rows:
        xn = x[jnp.asarray(sys.sensor_rows)]
        sig2 = model.sensor_sigma.astype(x.dtype) ** 2
        return (
            jnp.concatenate([jnp.stack(r), xn - z]) if r else xn - z,
            jnp.concatenate([jnp.stack(s), sig2]) if s else sig2,
            jnp.concatenate([jnp.stack(mag), jnp.abs(xn) + jnp.abs(z)])
            if mag
            else jnp.abs(xn) + jnp.abs(z),
        )
    return jnp.stack(r), jnp.stack(s), jnp.stack(mag)


def _jacobian(model, sys, x, z):
    return jax.jacfwd(lambda y: _rows(model, sys, y, z)[0])(x)


# --- statistics under suspensions --------------------------------------------------


class _Fit(NamedTuple):
    """One trial's factorization (general path; arrays of one trial)."""

    u: Array  # [M] whitened parity vector: D = ‖u‖²
    bw: Array  # [M, M] rows of the whitened parity basis (zero columns beyond dof)
    dof: Array
    conflict: Array  # exact rows contradict each other (D = inf)
    x: Array  # [N] estimate
    residual: Array  # [M] normalized residuals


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
    return _Fit(u, bw, jnp.sum(pos).astype(jnp.int32), conflict, x_hat, resid)


def _general(model, sys, z, params, iterations, eps, rows):
    """Gauss–Newton to the unsuspended fit; under each mask of `rows` [n_masks, k] the
    fit again at that linearization with the mask's rows removed (masks as row weights:
    exact whatever the exact rows, missing readings and exact-only redundancies)."""
    m = with_params(model, params)
    x = _initial(m, sys, z)
    for step in range(iterations + 1):
        r, s, mag = _rows(m, sys, x, z)
        J = _jacobian(m, sys, x, z)
        fit = _fit_general(J, r, s, mag, x, eps)
        if step < iterations:
            x = jnp.where(jnp.isfinite(fit.x), fit.x, x)
    if rows is None:
        return fit, None

    def under(removed):
        off = jnp.zeros((r.shape[0] + 1,), bool).at[removed].set(True)[:-1]
        return _fit_general(J, jnp.where(off, jnp.nan, r), s, mag, x, eps)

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
    return _Basis(rho, gam, b0, pinv, observable, rank, int((~pos).sum()))


class _Factor(NamedTuple):
    """The factorization for one set of row variances (fast path), per group."""

    T: Array  # [p, M]: u = T (rho r)
    leverage: Array  # [M] Ω_ii = ‖Bw_i‖²
    tol: Array
    ok: Array
    Q: Array | None  # [n_masks, k, p] row-space bases of Bw[R] per mask
    rank: Array | None  # [n_masks]


def _factor(b0, rho, s, rows, eps) -> _Factor:
    """Cholesky of C = B0ᵀ diag(s̃) B0 for each row of s [G, M] (distinct variances),
    and under each mask the row space of Bw[R] (SVD: rank and an orthonormal basis).
    Host float64: a handful of small stacked factorizations, no compile."""
    b0, rho, s = (np.asarray(a, np.float64) for a in (b0, rho, s))
    st = rho**2 * s
    C = np.einsum("mp,gm,mq->gpq", b0, st, b0)
    ok = np.all(np.isfinite(C), axis=(1, 2)) & np.all(st >= 0, axis=1)
    eye = np.eye(C.shape[1])
    L = np.empty_like(C)
    for g in range(C.shape[0]):
        try:
            L[g] = np.linalg.cholesky(C[g] if ok[g] else eye)
        except np.linalg.LinAlgError:  # not positive definite: the general path takes it
            L[g], ok[g] = eye, False
    T = np.linalg.solve(L, np.broadcast_to(b0.T, (C.shape[0], *b0.T.shape)))  # [G, p, M]
    lev = np.sum(T**2, axis=1)
    tol = 1e3 * eps * np.sqrt(np.max(lev, axis=1))
    if rows is None:
        return _Factor(T, lev, tol, ok, None, None)
    bw = np.concatenate([T.transpose(0, 2, 1), np.zeros((T.shape[0], 1, T.shape[1]))], axis=1)
    A = bw[:, np.asarray(rows)]  # [G, n_masks, k, p]
    _, sv, vt = np.linalg.svd(A, full_matrices=False)
    keep = sv > tol[:, None, None]
    return _Factor(T, lev, tol, ok, vt * keep[..., None], keep.sum(-1).astype(np.int32))


def _device(f: _Factor, dtype) -> _Factor:
    return jax.tree.map(lambda a: jnp.asarray(a, dtype if a.dtype.kind == "f" else a.dtype), f)


@eqx.filter_jit
def _apply(f: _Factor, group, basis, dof, r, s, x0, table, reweigh=None):
    """Per trial (fast path): detection arrays, or consistency under each mask.

    With few groups (distinct variance vectors) every group is applied to every trial as
    one matrix product and each trial keeps its own: dense work instead of per-trial
    gathers of [p, M] and [n_masks, k, p] matrices. Under a mask, D_R = ‖u‖² − ‖Q u‖²
    (Q orthonormal rows): exact to eps·D, far below any threshold for D < 1e4 / eps.
    `reweigh` = (model, readings, params, observable): also return the row variances
    at the estimate ("settled"), for variances that depend on x.
    """
    rho, gam, pinv = basis
    g_count = f.T.shape[0]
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
        dofm = dof - f.rank[group]
        thr = table[jnp.clip(dofm - 1, 0, table.shape[0] - 1), 0]
        return {"consistent": ~((dofm >= 1) & ~(dm <= thr)), "masked": dm, "masked_dof": dofm}
    if g_count <= _DENSE_GROUPS:
        omega = jnp.take_along_axis(
            jnp.einsum("gpm,bp->bgm", f.T, u), group[:, None, None], axis=1
        )[:, 0]
    else:
        omega = jnp.einsum("bpm,bp->bm", f.T[group], u)
    st = rho[None, :] ** 2 * s
    x = x0 - gam[None, :] * ((rt - st * omega) @ pinv.T)
    lev, tol = f.leverage[group], f.tol[group][:, None]
    safe = (st > 0) & (lev > tol)
    resid = jnp.where(safe, omega / jnp.sqrt(jnp.where(safe, lev, 1.0)), 0.0)
    thr = table[jnp.clip(dof - 1, 0, table.shape[0] - 1), 0]
    return {
        "reject": (dof >= 1) & ~(d <= thr),
        "statistic": d,
        "dof": jnp.full(d.shape, dof, jnp.int32),
        "threshold": jnp.full(d.shape, thr),
        "estimate": x,
        "residual": resid,
    } | ({} if reweigh is None else {"reweighed": _reweigh(x, x0, *reweigh)})


def _reweigh(x, x0, model, readings, params, observable):
    model, params = cast(model, readings.dtype), cast(params, readings.dtype)
    sys = _system(model)
    x = jnp.where(observable[None, :], x, x0)
    return jax.vmap(lambda z, p, x: _rows(with_params(model, p), sys, x, z)[1])(readings, params, x)


_DENSE_GROUPS = 8
# Groups are padded to a power of two from 2: one and two distinct variance vectors (all
# thrusters on; one off) share one compiled kernel.
_MIN_GROUPS = 2


@eqx.filter_jit
def _linearize(model, readings, params):
    """Per trial: initial guess x0 [N], residuals r [M] and variances s [M] at x0."""
    model, params = cast(model, readings.dtype), cast(params, readings.dtype)
    sys = _system(model)

    def trial(z, p):
        m = with_params(model, p)
        x0 = _initial(m, sys, z)
        r, s, _ = _rows(m, sys, x0, z)
        return x0, r, s

    return jax.vmap(trial)(readings, params)


# --- the mode ---------------------------------------------------------------------


def _depends(fn, *args) -> bool:
    """Whether any output of fn depends on its inputs (jaxpr data flow; conservative)."""
    jaxpr = jax.make_jaxpr(fn)(*args).jaxpr
    dep = set(jaxpr.invars)
    for eqn in jaxpr.eqns:
        if any(isinstance(v, jcore.Var) and v in dep for v in eqn.invars):
            dep.update(v for v in eqn.outvars)
    return any(isinstance(v, jcore.Var) and v in dep for v in jaxpr.outvars)


def _removed_rows(sys: System, masks: np.ndarray) -> np.ndarray:
    """[n_masks, k_max] rows each mask removes, padded with n_rows."""
    rows = [np.flatnonzero(mask[sys.row_object]) for mask in masks]
    k = max(1, max(len(r) for r in rows))
    out = np.full((len(rows), k), sys.n_rows, dtype=np.int32)
    for i, r in enumerate(rows):
        out[i, : len(r)] = r
    return out


class GlobalParity(AbstractMode):
    """The whole model as one least-squares constraint system and one χ² test.

    iterations: Gauss–Newton steps for models whose rows are nonlinear (a linear model
        needs one, and gets one). Suspensions are evaluated at the unsuspended
        linearization (exact for linear models).
    chunk: trials per kernel call (fixed shapes; compiled once per size).
    solver: "auto" (default): for a Jacobian that does not change between trials
        (linear models), one host factorization per call and every suspension by the
        deletion formula (rank-k downdates); other trials per trial. "per_trial": every
        trial its own factorization and every suspension its own solve (masks as row
        weights): the general path, for cross-checks and timing.
    """

    iterations: int = eqx.field(static=True, default=4)
    chunk: int = eqx.field(static=True, default=4096)
    solver: str = eqx.field(static=True, default="auto")
    name: ClassVar[str] = "global"

    def __check_init__(self):
        if not isinstance(self.iterations, int) or self.iterations < 1:
            raise ValueError(
                f"GlobalParity: iterations must be an int >= 1; got {self.iterations!r}."
            )
        if self.solver not in ("auto", "per_trial"):
            raise ValueError(
                f"GlobalParity: solver must be 'auto' or 'per_trial'; got {self.solver!r}."
            )
        if not isinstance(self.chunk, int) or self.chunk < 1:
            raise ValueError(f"GlobalParity: chunk must be an int >= 1; got {self.chunk!r}.")

    def test_names(self, model):
        return ("model",)

    def max_dof(self, model):
        return _system(model).n_rows

    def row_names(self, model):
        return _system(model).row_names

    def validate(self, model, test):
        if not isinstance(test, ChiSquare):
            raise ValueError(
                f"mode='global' runs the chi-square test of the whole model; got {test!r}. "
                "Fixed-threshold tests compare values at one node: use mode='one_pass'."
            )
        _system(model)

    # The work: host checks and routing, then the kernels.

    def _prepare(self, model, readings, params):
        sys = _system(model)
        dtype = readings.dtype
        eps = float(jnp.finfo(dtype).eps)
        finite = np.asarray(jnp.all(jnp.isfinite(readings), axis=1))
        ref = int(np.argmax(finite)) if finite.any() else 0
        p_ref = jax.tree.map(lambda a: a[ref], params)
        x_ref, J, s = _reference(model, readings[ref], p_ref)
        J, s = np.asarray(J, np.float64), np.asarray(s, np.float64)
        # J carries the rounding of the batch's dtype: rank decisions use its eps.
        basis = _cached_basis(J, s, eps)
        if basis.rank == sys.n_rows or basis.b0.shape[1] + basis.exact_only == 0:
            names = [model.node_names[i] for i in np.flatnonzero(~basis.observable)]
            raise ValueError(
                f"mode='global': the model has no redundancy ({sys.n_rows} rows, rank "
                f"{basis.rank}): no reading can be checked against another, so nothing can be "
                "detected. "
                + (f"Unobservable nodes: {names}. " if names else "")
                + "Add sensors, or relations that tie the sensed nodes together."
            )
        fields = tuple(sorted((k, tuple(sorted(v))) for k, v in params.items()))
        linear = not _varies(model, fields, "jacobian")
        fast = linear and basis.exact_only == 0 and self.solver == "auto"
        return sys, basis, fast, finite, eps, fields

    def _run(self, model, readings, params, masks, table, place, carry=None):
        """Detection arrays (masks None) or {"consistent": [B, n_masks]}, and the carry."""
        prep = self._prepare(model, readings, params) if carry is None else carry.prep
        sys, basis, fast, finite, eps, fields = prep
        if carry is not None:
            finite = carry.fast
        n = readings.shape[0]
        rows = None if masks is None else jnp.asarray(_removed_rows(sys, masks))
        out = {}
        todo = np.arange(n)
        lin = None
        if fast:
            idx = np.flatnonzero(finite)
            ok, lin = self._fast(
                model, readings, params, idx, basis, rows, table, eps, fields, out, carry, place
            )
            todo = np.concatenate([idx[~ok], np.flatnonzero(~finite)])
        if todo.size:
            # A linear model converges in one Gauss–Newton step.
            its = self.iterations if not fast else 1
            self._blocks(
                _general_kernel,
                np.sort(todo),
                (model, its, eps),
                readings,
                params,
                rows,
                table,
                place,
                out,
                general=True,
            )
        routed = np.zeros(n, bool)
        routed[np.setdiff1d(np.arange(n), todo)] = True
        return out, _Carry(prep, routed, lin)

    def _fast(
        self, model, readings, params, idx, basis, rows, table, eps, fields, out, carry, place
    ):
        """Complete trials of a model with a constant Jacobian: one factorization per
        distinct variance vector (the host groups them over the whole call), a few
        matrix products per trial. Returns which trials it could represent (the others
        go to the general path) and their linearization (x0, r, s), reused by isolation."""
        n = readings.shape[0]
        dtype = readings.dtype
        rho, gam, b0, pinv = (jnp.asarray(a, dtype) for a in basis[:4])
        dof = basis.b0.shape[1]
        varies = _varies(model, fields, "variance")
        lin = (
            np.zeros((n, model.n_nodes), dtype),
            np.zeros((n, basis.rho.size), dtype),
            np.zeros((n, basis.rho.size), dtype),
        )
        if idx.size == 0:
            return np.ones(0, bool), lin
        size = min(self.chunk, padded_size(idx.size))
        parts = list(blocks(idx, size))
        # Blocks are cut on the host (CPU arrays: no device gathers to dispatch).
        host = jax.tree.map(np.asarray, (readings, params))
        inputs, x0s, rs, ss = [], [], [], []
        for _, take in parts:
            z, p = place(jax.tree.map(lambda a, take=take: a[take], host))
            inputs.append((z, p))
            if carry is not None:
                x0, r, s = (a[take] for a in carry.lin)
            else:
                x0, r, s = _linearize(model, z, p)
            x0s.append(x0)
            rs.append(r)
            ss.append(np.asarray(s))

        def apply(f, inv, k, reweigh):
            sl = inv[k * size : (k + 1) * size]
            extra = (*inputs[k], jnp.asarray(basis.observable)) if reweigh else None
            return _apply(
                f,
                sl,
                (rho, gam, pinv),
                dof,
                rs[k],
                jnp.asarray(ss[k]),
                x0s[k],
                table,
                None if extra is None else (model, *extra),
            )

        # Iteratively reweighted: variances that depend on x are re-evaluated at the
        # estimate until they settle (the spacecraft's settle at once). Isolation starts
        # from detection's settled variances.
        settle = varies and carry is None
        for _ in range(self.iterations if settle else 1):
            groups, inv = _groups(np.concatenate(ss))
            f = _device(_factor(basis.b0, basis.rho, groups, None if settle else rows, eps), dtype)
            results = [apply(f, inv, k, settle) for k in range(len(parts))]
            if not settle:
                break
            moved = False
            for k, res in enumerate(results):
                s_new = np.asarray(res.pop("reweighed"))
                step = ~np.all(np.isclose(s_new, ss[k], rtol=1e-5, atol=0.0), axis=1)
                if step.any():
                    ss[k] = np.where(step[:, None], s_new, ss[k])
                    moved = True
            if not moved:
                break
        if settle and rows is not None:
            groups, inv = _groups(np.concatenate(ss))
            f = _device(_factor(basis.b0, basis.rho, groups, rows, eps), dtype)
            results = [apply(f, inv, k, False) for k in range(len(parts))]
        ok_all = np.asarray(f.ok)[np.asarray(inv)]
        kept = []
        for k, ((block, _), res) in enumerate(zip(parts, results, strict=True)):
            ok = ok_all[k * size : k * size + block.size]
            res = {key: np.array(v[: block.size]) for key, v in res.items()}
            if "estimate" in res:
                res["estimate"][:, ~basis.observable] = np.nan
            _store(out, res, block, ok, n)
            for a, v in zip(lin, (x0s[k], rs[k], ss[k]), strict=True):
                a[block] = np.asarray(v)[: block.size]
            kept.append(ok)
        return np.concatenate(kept), lin

    def _blocks(
        self, kernel, idx, static, readings, params, rows, table, place, out, general=False
    ):
        ok_all = np.ones(idx.size, bool)
        if idx.size == 0:
            return ok_all
        size = min(self.chunk if not general else min(self.chunk, 256), padded_size(idx.size))
        pos = 0
        for block, take in blocks(idx, size):
            sub = place(jax.tree.map(lambda a, take=take: a[take], (readings, params)))
            res = kernel(*static, *sub, rows, table)
            res = jax.tree.map(lambda a, k=block.size: np.asarray(a)[:k], res)
            ok = res.pop("ok")
            ok_all[pos : pos + block.size] = ok
            _store(out, res, block, ok, readings.shape[0])
            pos += block.size
        return ok_all

    def detect(self, model, readings, params, test, table, place) -> Detection:
        out, carry = self._run(model, readings, params, None, table, place)
        nan = jnp.full((readings.shape[0], 1), jnp.nan, readings.dtype)
        tests = NodeStats(
            jnp.asarray(out["reject"])[:, None],
            jnp.asarray(out["statistic"])[:, None],
            jnp.asarray(out["dof"])[:, None],
            jnp.asarray(out["threshold"])[:, None],
            nan,
            nan,
        )
        return Detection(tests, jnp.asarray(out["estimate"]), jnp.asarray(out["residual"]), carry)

    def isolate(self, model, readings, params, masks, test, table, *, chunk, place, carry=None):
        mode = self if chunk is None else eqx.tree_at(lambda m: m.chunk, self, int(chunk))
        out, _ = mode._run(model, readings, params, masks, table, place, carry)
        return out["consistent"]

    def statistics(self, model, readings, masks, *, params=None):
        """(D, dof), [batch, n_masks] each: the whole model's statistic under each
        suspension mask [n_masks, n_objects] (where `isolate` compares them with the
        thresholds). Readings [batch, n_sensors]."""
        from ..engine import _validate_params

        readings = jnp.asarray(readings)
        p = _validate_params(model, params, readings.shape[0])
        table = jnp.zeros((1, 1), readings.dtype)
        out, _ = self._run(model, readings, p, np.asarray(masks, bool), table, lambda t: t)
        return out["masked"], out["masked_dof"]


class _Carry(NamedTuple):
    """What isolation reuses from detection: the host factorization, which trials the
    fast path took, and their settled linearization (x0, r, s), by trial."""

    prep: tuple
    fast: np.ndarray
    lin: tuple | None

    def take(self, rows: np.ndarray) -> _Carry:
        lin = None if self.lin is None else tuple(a[rows] for a in self.lin)
        return _Carry(self.prep, self.fast[rows], lin)


def _store(out: dict, res: dict, block: np.ndarray, ok: np.ndarray, n: int) -> None:
    for key, val in res.items():
        if key not in out:
            out[key] = np.zeros((n, *val.shape[1:]), val.dtype)
        out[key][block[ok]] = val[ok]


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


def _outputs(fit: _Fit, masked: _Fit | None, table):
    ok = jnp.ones((), bool)
    if masked is not None:
        rej, d, dof, _ = jax.vmap(lambda f: _stats(f, table))(masked)
        return {"consistent": ~rej, "masked": d, "masked_dof": dof, "ok": ok}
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
def _general_kernel(model, iterations, eps, readings, params, rows, table):
    model, params = cast(model, readings.dtype), cast(params, readings.dtype)
    sys = _system(model)

    def trial(z, p):
        return _outputs(*_general(model, sys, z, p, iterations, eps, rows), table)

    return jax.vmap(trial)(readings, params)


@eqx.filter_jit
def _reference(model, z, params):
    model, params = cast(model, z.dtype), cast(params, z.dtype)
    sys = _system(model)
    m = with_params(model, params)
    x = _initial(m, sys, z)
    r, s, _ = _rows(m, sys, x, z)
    return x, _jacobian(m, sys, x, z), s


_VARIES: dict = {}  # id(model) -> (model, {(fields, what): bool}); the model kept alive


def _varies(model, fields, what: str) -> bool:
    """Whether the Jacobian (what="jacobian") or the row variances ("variance") depend
    on x or on the per-trial parameter fields `fields` (jaxpr data flow; conservative)."""
    held, known = _VARIES.get(id(model), (None, {}))
    if held is not model:
        if len(_VARIES) > 32:
            _VARIES.clear()
        known = {}
        _VARIES[id(model)] = (model, known)
    if (fields, what) not in known:
        sys = _system(model)
        index = {n: i for i, n in enumerate(model.component_names)}
        leaves = {n: {f: getattr(model.components[index[n]], f) for f in fs} for n, fs in fields}
        x, z = jnp.zeros((model.n_nodes,)), jnp.zeros((model.n_sensors,))
        if what == "jacobian":
            fn = lambda x, p: _jacobian(with_params(model, p), sys, x, z)  # noqa: E731
        else:
            fn = lambda x, p: _rows(with_params(model, p), sys, x, z)[1]  # noqa: E731
        known[(fields, what)] = _depends(fn, x, leaves)
    return known[(fields, what)]
