"""A plain per-trial reference of the global mode: the oracle of `scs_jax.modes.GlobalParity`.

One trial and one suspension at a time, in NumPy float64, with nothing shared with the
engine but the declared objects: rows re-derived from the components (a forward
relation, target among the component's outputs, is the constraint x_t − f(x_s) = 0 with
variance q; a sensor is x_node − z = 0 with variance σ²), Jacobians from central finite
differences, and the equality-constrained weighted least squares solved by the
null-space method: exact rows (variance 0) as constraints J_E δ = −r_E, the noisy rows
whitened and solved by least squares on the constraints' null space. Each suspension is
solved from scratch (its own Gauss–Newton), so the engine's deletion formula and its
shared linearization are checked independently.

    D = ‖whitened residual of the noisy rows‖²,  dof = n_noisy − rank(noisy rows on null(J_E))

and D = inf when the exact rows cannot all hold.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, NamedTuple

import equinox as eqx
import jax
import numpy as np
import scipy.stats

from ..diagnosis import DEFAULT_PFA
from ..diagnosis import pfa_vector as _pfa_vector
from ..model import CompiledModel
from ..suspensions import candidate_masks

__all__ = ["Diagnosis", "diagnose", "fit"]

FD_STEP = 6e-6
RANK_TOL = 1e-9


class Fit(NamedTuple):
    statistic: float
    dof: int
    estimate: np.ndarray  # [n_nodes]
    conflict: bool


class Diagnosis(NamedTuple):
    detected: np.ndarray  # [batch]
    suspects: np.ndarray  # [batch, n_candidates]
    statistic: np.ndarray  # [batch] unsuspended D
    dof: np.ndarray  # [batch]
    candidate_names: tuple[str, ...]


def _relations(model: CompiledModel, params: Mapping[str, Mapping[str, Any]]):
    comps = list(model.components)
    for name, fields in params.items():
        i = model.component_names.index(name)
        keys = tuple(fields)
        comps[i] = eqx.tree_at(
            lambda c, keys=keys: tuple(getattr(c, k) for k in keys),
            comps[i],
            tuple(np.asarray(fields[k], dtype=float) for k in keys),
        )
    return comps


def _rows(model: CompiledModel, comps, z: np.ndarray):
    """[(object id, f(x) -> (residual, variance), nodes it reads)] for every row."""
    node = {n: i for i, n in enumerate(model.node_names)}
    rows = []
    for ci, c in enumerate(comps):
        for rel in c.relations():
            if rel.target not in c.outputs:
                continue
            t, srcs = node[rel.target], [node[s] for s in rel.sources]

            def row(x, rel=rel, t=t, srcs=srcs):
                xs = [float(x[u]) for u in srcs]
                f = float(rel.fn(*xs))
                q = float(rel.q(*xs)) if callable(rel.q) else float(np.asarray(rel.q))
                return x[t] - f, q

            rows.append((ci, row, (t, *srcs)))
    n_comp = len(comps)
    sigma = np.asarray(model.sensor_sigma, dtype=float)
    for si, v in enumerate(model.sensor_node):

        def row(x, v=v, si=si):
            return x[v] - z[si], sigma[si] ** 2

        rows.append((n_comp + si, row, (v,)))
    return rows


def fit(
    model: CompiledModel,
    readings: np.ndarray,
    suspended: np.ndarray | None = None,
    params: Mapping[str, Mapping[str, Any]] | None = None,
    x0: np.ndarray | None = None,
    iterations: int = 30,
) -> Fit:
    """The whole model's WLS fit and parity statistic for one trial [n_sensors] with the
    objects `suspended` [n_objects] (bool) removed. NaN readings drop their rows."""
    with jax.default_device(jax.devices("cpu")[0]):
        comps = _relations(model, params or {})
        z = np.asarray(readings, dtype=float)
        rows = _rows(model, comps, z)
        off = np.zeros(model.n_objects, bool) if suspended is None else np.asarray(suspended)
        keep = [(row, reads) for obj, row, reads in rows if not off[obj]]
        x = np.zeros(model.n_nodes) if x0 is None else np.asarray(x0, dtype=float).copy()
        n = model.n_nodes
        for _ in range(iterations):
            rs = np.array([row(x) for row, _ in keep]).reshape(-1, 2)
            r, s = rs[:, 0], rs[:, 1]
            ok = np.isfinite(r) & np.isfinite(s)
            J = np.zeros((len(keep), n))
            for i, (row, reads) in enumerate(keep):
                for j in set(reads):
                    h = FD_STEP * max(1.0, abs(x[j]))
                    e = np.zeros(n)
                    e[j] = h
                    J[i, j] = (row(x + e)[0] - row(x - e)[0]) / (2 * h)
            ok &= np.all(np.isfinite(J), axis=1)
            r, s, J = r[ok], s[ok], J[ok]
            delta, d, dof, conflict = _constrained_step(J, r, s)
            x = x + delta
            if np.max(np.abs(delta) / np.maximum(1.0, np.abs(x)), initial=0.0) < 1e-13:
                break
        return Fit(d, dof, x, conflict)


def _constrained_step(J, r, s):
    """Gauss–Newton step of min Σ_noisy r_i²/s_i s.t. exact rows, with D and dof there."""
    exact = s == 0
    je, re = J[exact], r[exact]
    w = 1 / np.sqrt(s[~exact])
    jn, rn = J[~exact] * w[:, None], r[~exact] * w
    n = J.shape[1]
    if je.shape[0]:
        u, sv, vt = np.linalg.svd(je, full_matrices=True)
        rank_e = int(np.sum(sv > RANK_TOL * max(sv.max(initial=0.0), 1.0)))
        dp = -np.linalg.pinv(je, rcond=RANK_TOL) @ re
        Z = vt[rank_e:].T
        scale = max(1.0, np.max(np.abs(re), initial=0.0), np.max(np.abs(je), initial=0.0))
        conflict = bool(np.linalg.norm(je @ dp + re) > 1e-7 * scale)
    else:
        dp, Z, conflict = np.zeros(n), np.eye(n), False
    H = jn @ Z
    t = -(rn + jn @ dp)
    if H.size:
        y, *_ = np.linalg.lstsq(H, t, rcond=RANK_TOL)
        sv = np.linalg.svd(H, compute_uv=False)
        rank = int(np.sum(sv > RANK_TOL * max(sv.max(initial=0.0), 1.0)))
    else:
        y, rank = np.zeros(Z.shape[1]), 0
    res = t - H @ y
    d = float(res @ res) if not conflict else float("inf")
    return dp + Z @ y, d, int(jn.shape[0] - rank), conflict


def diagnose(
    model: CompiledModel,
    readings: np.ndarray,
    *,
    pfa: float = DEFAULT_PFA,
    candidates="singles",
    params: Mapping[str, Mapping[str, Any]] | None = None,
    x0: np.ndarray | None = None,
) -> Diagnosis:
    """Global-mode diagnosis of readings [batch, n_sensors], one trial and candidate at a
    time. x0 [batch, n_nodes]: starting points (default 0; a linear model needs none)."""
    readings = np.asarray(readings, dtype=float)
    pfa = float(_pfa_vector(model, pfa, ("model",)))  # validated as the engine does
    names, masks = candidate_masks(model, candidates)
    params = params or {}
    batch = readings.shape[0]
    detected = np.zeros(batch, bool)
    suspects = np.zeros((batch, len(names)), bool)
    stat, dofs = np.zeros(batch), np.zeros(batch, np.int64)

    def reject(f: Fit) -> bool:
        if f.conflict:
            return True
        return f.dof >= 1 and f.statistic > scipy.stats.chi2.isf(pfa, f.dof)

    for b in range(batch):
        here = {c: {k: np.asarray(v)[b] for k, v in fs.items()} for c, fs in params.items()}
        start = None if x0 is None else x0[b]
        nominal = fit(model, readings[b], None, here, start)
        stat[b], dofs[b] = nominal.statistic, nominal.dof
        detected[b] = reject(nominal)
        if detected[b]:
            for i, mask in enumerate(masks):
                suspects[b, i] = not reject(fit(model, readings[b], mask, here, nominal.estimate))
    return Diagnosis(detected, suspects, stat, dofs, names)
