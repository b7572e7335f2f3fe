"""The general path on a smaller system: exact intermediate nodes eliminated.

A node written by one exact relation (q = 0, its only writer among the constraint rows,
not among its own sources) is a function of the others: x_t = f(x_src). Its row
x_t − f(x_src) = 0 is solved for x_t instead of being a row of the fit, level by level
(an eliminated node may read others, in dependency order), so the grid's P and Q nodes
and most models' derived quantities leave the system. With E those rows, T their
targets and K the other nodes, the linearized rows give

    J_ET dx_T + J_EK dx_K = −r_E   (J_ET unit lower triangular in dependency order)
    dx_T = A dx_K + b,  A = −J_ET⁻¹ J_EK,  b = −J_ET⁻¹ r_E,

and the other rows R become r_R + J_RT b + (J_RK + J_RT A) dx_K: the same weighted
least-squares problem, the same D, dof and estimate (exact, not an approximation), on
|R| rows and |K| unknowns. A suspension removes rows of R, or frees an eliminated node
(its row's fault f enters R's rows along G = J_RT J_ET⁻¹ e): every one a set of fault
directions, and every one by the deletion formula from the reduced fit,
D_F = D − ‖P u‖², P the projector on the span of Bwᵀ F.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._missing import project


class Elimination(NamedTuple):
    """Static: which rows are eliminated and how the rest are indexed (tuples: hashable)."""

    rows: tuple[int, ...]  # E: eliminated constraint rows, in dependency order
    targets: tuple[int, ...]  # T: their target nodes
    keep: tuple[int, ...]  # K: the other nodes
    rest: tuple[int, ...]  # R: the other rows
    column: tuple[int, ...]  # full row (and the pad n_rows) -> fault-direction column


def elimination(constraints, n_rows: int, n_nodes: int, s_ref: np.ndarray):
    """The eliminable exact rows of a system whose constraint rows are `constraints`
    ((comp, local, target, sources) per row, rows 0..), exact where the reference
    variances `s_ref` [n_rows] are 0; None when there are none."""
    writers: dict[int, list[int]] = {}
    for i, (_, _, target, _) in enumerate(constraints):
        writers.setdefault(target, []).append(i)
    candidate = {
        target: i
        for i, (_, _, target, srcs) in enumerate(constraints)
        if s_ref[i] == 0 and len(writers[target]) == 1 and target not in srcs
    }
    order, done = [], set()
    grew = True
    while grew:  # dependency order; nodes on a cycle of candidates stay in the fit
        grew = False
        for target, i in candidate.items():
            if target in done:
                continue
            srcs = constraints[i][3]
            if all(u not in candidate or u in done for u in srcs):
                order.append(i)
                done.add(target)
                grew = True
    if not order:
        return None
    targets = tuple(constraints[i][2] for i in order)
    keep = tuple(v for v in range(n_nodes) if v not in done)
    rest = tuple(i for i in range(n_rows) if i not in set(order))
    column = np.full(n_rows + 1, len(rest) + len(order), np.int64)
    column[list(rest)] = np.arange(len(rest))
    column[order] = len(rest) + np.arange(len(order))
    return Elimination(tuple(order), targets, keep, rest, tuple(int(c) for c in column))


class Reduced(NamedTuple):
    """One linearization, reduced (arrays of one trial)."""

    J: jax.Array  # [|R|, |K|]
    r: jax.Array  # [|R|]
    A: jax.Array  # [|T|, |K|]
    b: jax.Array  # [|T|]
    G: jax.Array  # [|R|, |E|] fault directions of the eliminated rows


def reduce(J, r, elim: Elimination) -> Reduced:
    E, T, K, R = (np.asarray(a, np.int64) for a in elim[:4])
    jet, jek, jrt = J[E][:, T], J[E][:, K], J[R][:, T]
    solve = jax.scipy.linalg.solve_triangular
    inv_rhs = solve(jet, jnp.concatenate([jek, r[E][:, None]], axis=1), lower=True)
    A, b = -inv_rhs[:, :-1], -inv_rhs[:, -1]
    G = solve(jet.T, jrt.T, lower=False).T  # J_RT J_ET⁻¹
    return Reduced(J[R][:, K] + jrt @ A, r[R] + jrt @ b, A, b, G)


def full_step(x, dx_k, red: Reduced, elim: Elimination):
    """x [N] moved by dx_K [|K|] and the eliminated nodes' dx_T = A dx_K + b."""
    K, T = np.asarray(elim.keep), np.asarray(elim.targets)
    return x.at[K].add(dx_k).at[T].add(red.A @ dx_k + red.b)


def deleted(fit, rho, red: Reduced, cols, eps):
    """(D, dof) [n_masks] under each mask, from the reduced fit: `cols` [n_masks, k] the
    columns of [I | G | 0] (the fault directions) each mask frees (`Elimination.column`
    of its rows)."""
    m = red.J.shape[0]
    directions = jnp.concatenate(
        [jnp.eye(m, dtype=red.J.dtype), red.G, jnp.zeros((m, 1), red.J.dtype)], axis=1
    )
    # Each mask's directions in parity coordinates: [p, n_masks, k]
    Pm = jnp.einsum("mp,mnk->pnk", fit.bw, rho[:, None, None] * directions[:, cols])
    gram = jnp.einsum("pnk,pnj->nkj", Pm, Pm)
    c = jnp.einsum("pnk,p->nk", Pm, fit.u)
    tol = 1e3 * eps * jnp.sqrt(jnp.max(jnp.sum(fit.bw**2, axis=1)))
    off, rank = project(gram, c, tol**2, 1e3 * float(jnp.finfo(Pm.dtype).eps))
    d = jnp.where(fit.conflict, jnp.inf, fit.u @ fit.u)
    return jnp.maximum(d - off, 0.0), fit.dof - rank
