"""Noise-free isolability: which candidates each single fault is confused with.

`isolability(model, readings, mode=...)` diagnoses, in the chosen mode, one trial per
object of the model with a *generic* fault in that object and no noise: a bias on a
sensor's reading, or independent biases on each of a component's forward relations
(entering its reverse relations as the same constraint would: y = f(x) + b reads back
as x = f⁻¹(y − b)). The suspects of each trial are a row of the isolability matrix: the
thesis's superstructures (§2.2.2), found by software (its future-work item 3).

`linear_isolability(model, readings)` is the linear-algebraic limit of the model: with
V a basis of the left null space of the rows' Jacobian, object o's fault is explained by
suspending c iff range(V[rows(o)]ᵀ) ⊆ range(V[rows(c)]ᵀ). The global mode reaches it
(tested); the one-pass mode's node-by-node rules can stop short of it.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from ..model import AbstractComponent, CompiledModel, Group, Model, Relation, Sensor
from ..modes.global_ import assembly, param_fields, trial
from ..modes.global_ import jacobian as _jacobian
from ..modes.global_ import rows as _rows
from ..modes.global_ import system as _system
from ..modes.one_pass import with_params
from ..suspensions import candidate_masks

__all__ = ["Isolability", "isolability", "linear_isolability", "linear_suspects"]

NOISE = 1e-6  # "vanishing noise": every σ and √q times this
PFA = 1e-6  # false alarms are scale-invariant, so P(FA) must be small too


class Isolability(NamedTuple):
    """matrix [n_faults, n_candidates] bool: candidate j is a suspect when object i is
    faulty (no noise). detectable [n_faults]: the fault is detected at all."""

    matrix: np.ndarray
    detectable: np.ndarray
    fault_names: tuple[str, ...]
    candidate_names: tuple[str, ...]
    mode: str

    def suspects(self, fault: str) -> list[str]:
        """The suspects of one object's fault."""
        row = self.matrix[self.fault_names.index(fault)]
        return [c for c, s in zip(self.candidate_names, row, strict=True) if s]

    def classes(self) -> list[tuple[str, ...]]:
        """Faults that cannot be told apart (each suspects the other), as groups."""
        col = {c: j for j, c in enumerate(self.candidate_names)}
        seen, out = set(), []
        for i, f in enumerate(self.fault_names):
            if f in seen or f not in col:
                continue
            group = tuple(
                g
                for k, g in enumerate(self.fault_names)
                if g in col and self.matrix[i, col[g]] and self.matrix[k, col[f]]
            )
            seen.update(group)
            out.append(group or (f,))
        return out

    def plot(self, ax=None):
        """The matrix as an image (matplotlib, the `plot` extra). Returns the axes."""
        import matplotlib.pyplot as plt

        if ax is None:
            _, ax = plt.subplots(
                figsize=(0.22 * len(self.candidate_names) + 2, 0.22 * len(self.fault_names) + 1.5)
            )
        ax.imshow(self.matrix, cmap="Greys", aspect="auto", interpolation="nearest")
        ax.set_xticks(range(len(self.candidate_names)), self.candidate_names, rotation=90)
        ax.set_yticks(range(len(self.fault_names)), self.fault_names)
        ax.set_xlabel("suspect")
        ax.set_ylabel("faulty object")
        ax.set_title(f"noise-free isolability ({self.mode})")
        return ax


class Biased(AbstractComponent):
    """A component with an additive fault on each of its forward relations (bias [n_out],
    a per-trial field): y = f(x) + b, and its reverse relations read y − b. Its process
    noise is scaled by noise² (vanishing noise)."""

    name: str = eqx.field(static=True)
    inputs: tuple[str, ...] = eqx.field(static=True)
    outputs: tuple[str, ...] = eqx.field(static=True)
    inner: AbstractComponent
    bias: Array
    noise: float = eqx.field(static=True)

    def __init__(self, inner: AbstractComponent, bias, noise: float = 1.0):
        self.name, self.inputs, self.outputs = inner.name, inner.inputs, inner.outputs
        self.inner, self.bias, self.noise = inner, bias, noise

    def relations(self) -> tuple[Relation, ...]:
        out = {y: i for i, y in enumerate(self.inner.outputs)}
        rels = []
        for rel in self.inner.relations():
            shift = tuple(out.get(s) for s in rel.sources)

            def args(xs, shift=shift):
                return [
                    x if k is None else x - self.bias[k] for x, k in zip(xs, shift, strict=True)
                ]

            if rel.target in out:
                k = out[rel.target]
                fn = lambda *xs, rel=rel, k=k, args=args: rel.fn(*args(xs)) + self.bias[k]  # noqa: E731
            else:
                fn = lambda *xs, rel=rel, args=args: rel.fn(*args(xs))  # noqa: E731
            q, n2 = rel.q, self.noise**2
            if callable(q):
                q = lambda *xs, q=q, args=args, n2=n2: n2 * q(*args(xs))  # noqa: E731
            else:
                q = n2 * q
            rels.append(Relation(rel.sources, rel.target, fn, q))
        return tuple(rels)


def _wrapped(model: CompiledModel, params, noise: float) -> CompiledModel:
    comps = with_params(model, params).components
    return Model(
        [Biased(c, np.zeros(len(c.outputs)), noise) for c in comps],
        [
            Sensor(n, model.node_names[v], noise * float(s))
            for n, v, s in zip(
                model.sensor_names, model.sensor_node, np.asarray(model.sensor_sigma), strict=True
            )
        ],
        [
            Group(g, tuple(model.object_names[i] for i in members))
            for g, members in zip(model.group_names, model.group_members, strict=True)
        ],
        nodes=model.node_names,
    ).build()


def _nominal(model, readings, params) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """x (global WLS of the nominal readings), row variances and J [M, N] there."""
    x, r, s, J = _linearized(model, jnp.asarray(readings)[None], params)
    return x[0], s[0], J[0]


def _linearized(model, z, params):
    """Per trial of z [B, n_sensors]: the global WLS estimate x [B, N] (0 where
    unobservable), the rows' residuals r and variances s [B, M] and J [B, M, N] there."""
    from ..diagnosis import diagnose

    d = diagnose(model, z, mode="global", candidates=[model.object_names[0]], params=params)
    x = jnp.where(jnp.isfinite(d.estimate), d.estimate, 0.0)
    asm = assembly(model, jnp.asarray(z).dtype, param_fields(params))
    return tuple(np.asarray(a) for a in (x, *_rows_and_jacobian(model, asm, z, params, x)))


@eqx.filter_jit
def _rows_and_jacobian(model, asm, z, params, x):
    sys = _system(model)

    def one(z, p, x):
        m = trial(asm, model.sensor_sigma, p)
        r, s, _ = _rows(m, sys, x, z)
        return r, s, _jacobian(m, sys, x, z)

    return jax.vmap(one)(z, params, x)


def isolability(
    model: CompiledModel,
    readings: Array,
    *,
    mode: str = "global",
    params: Mapping[str, Mapping[str, Any]] | None = None,
    candidates: str = "singles",
) -> Isolability:
    """The suspects of every single fault at vanishing noise, diagnosed in `mode`.

    Args:
        readings: [n_sensors] noise-free nominal readings (a consistent operating point;
            nonlinear models are diagnosed there). Each row's fault is one to two of its
            standard deviations (1e-3 of its value where exact) while every σ and √q is
            scaled by NOISE, so the fault dwarfs the noise on every path.
        params: nominal per-trial fields {component: {field: value}} (no batch axis).
        mode: "global" (default; as `GlobalParity(relinearize=True)`: every suspension
            solved by its own Gauss–Newton, so nonlinear models reach their linear
            limit), "one_pass", or a mode object (used as given).
    """
    z = np.asarray(readings, dtype=float)
    if z.shape != (model.n_sensors,):
        raise ValueError(
            f"readings must be one nominal trial [n_sensors={model.n_sensors}]; got {z.shape}."
        )
    params = {
        c: {f: jnp.asarray(v)[None] for f, v in fs.items()} for c, fs in (params or {}).items()
    }
    x, s, _ = _nominal(model, z, params)
    sys = _system(model)
    sd = np.sqrt(np.maximum(s, 0.0))
    n_comp, n_obj = len(model.component_names), model.n_objects
    rng = np.random.default_rng(0)  # generic directions: independent random sizes
    size = rng.uniform(1.0, 2.0, size=sys.n_rows)
    scale = np.where(sd > 0, sd, 1e-3 * np.maximum(1.0, np.abs(_row_values(sys, x, z))))
    wrapped = _wrapped(model, jax.tree.map(lambda a: a[0], params), NOISE)
    trials = np.repeat(z[None], n_obj, axis=0)
    bias = {
        c: np.zeros((n_obj, len(wrapped.components[i].outputs)))
        for i, c in enumerate(model.component_names)
    }
    for row, (ci, _, t, _) in enumerate(sys.constraints):
        comp = model.components[ci]
        k = comp.outputs.index(model.node_names[t])
        bias[model.component_names[ci]][ci, k] = size[row] * scale[row]
    for si in range(model.n_sensors):
        row = len(sys.constraints) + si
        trials[n_comp + si, si] += size[row] * scale[row]
    d = _diagnose(wrapped, trials, bias, mode, candidates)
    names = model.object_names
    return Isolability(
        np.asarray(d.suspects), np.asarray(d.detected), names, d.candidate_names, mode
    )


def _diagnose(model, trials, bias, mode, candidates):
    from ..diagnosis import diagnose
    from ..modes import GlobalParity

    if isinstance(mode, str) and mode == "global":
        # Each suspension re-linearized: at vanishing noise a nonlinear model's first-order
        # solve leaves the fault's second-order residual, which then rejects everything.
        mode = GlobalParity(relinearize=True)
    with jax.enable_x64(True):
        p = {c: {"bias": jnp.asarray(b)} for c, b in bias.items()}
        return diagnose(
            model,
            jnp.asarray(trials, jnp.float64),
            pfa=PFA,
            mode=mode,
            params=p,
            candidates=candidates,
            compact=False,
        )


def _row_values(sys, x, z) -> np.ndarray:
    cons = [abs(x[t]) for _, _, t, _ in sys.constraints]
    return np.concatenate([np.asarray(cons, float), np.abs(z)])


def _parity_space(J: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """(V, rho): an orthonormal basis [M, p] of the left null space of the scaled
    Jacobian rho·J·gamma, and the row scales rho. At vanishing noise the rows' σ play no
    part: rows and columns are scaled to unit size for conditioning only (the subspace
    relations used here do not depend on it)."""
    rownorm = np.max(np.abs(J), axis=1)
    rho = 1 / np.where(rownorm > 0, rownorm, 1)
    jh = rho[:, None] * J
    norm = np.linalg.norm(jh, axis=0)
    jh = jh / np.where(norm > 0, norm, 1)
    u, sv, _ = np.linalg.svd(jh, full_matrices=True)
    rank = int(np.sum(sv > tol * max(sv.max(initial=0.0), 1e-300)))
    return u[:, rank:], rho


def linear_isolability(
    model: CompiledModel,
    readings: Array,
    *,
    params: Mapping[str, Mapping[str, Any]] | None = None,
    candidates: str = "singles",
    tol: float = 1e-8,
) -> Isolability:
    """The model's linear-algebraic isolability at the nominal point `readings`
    [n_sensors] (plain NumPy on the `jax.jacfwd` Jacobian of the rows)."""
    z = np.asarray(readings, dtype=float)
    with jax.enable_x64(True):
        params = {
            c: {f: jnp.asarray(v, jnp.float64)[None] for f, v in fs.items()}
            for c, fs in (params or {}).items()
        }
        _, _, J = _nominal(model, z, params)
    sys = _system(model)
    V, _ = _parity_space(J, tol)
    names, masks = candidate_masks(model, candidates)

    def rank_of(rows) -> int:
        return int(np.linalg.matrix_rank(V[rows], tol=tol)) if len(rows) else 0

    rows_of = [np.flatnonzero(m[sys.row_object]) for m in masks]
    matrix = np.zeros((model.n_objects, len(names)), bool)
    detectable = np.zeros(model.n_objects, bool)
    for o in range(model.n_objects):
        ro = np.flatnonzero(sys.row_object == o)
        detectable[o] = rank_of(ro) > 0
        if not detectable[o]:
            continue
        for j, rc in enumerate(rows_of):
            matrix[o, j] = rank_of(np.union1d(rc, ro)) == rank_of(rc)
    return Isolability(matrix, detectable, model.object_names, names, "linear")


def linear_suspects(
    model: CompiledModel,
    readings: Array,
    *,
    params: Mapping[str, Mapping[str, Any]] | None = None,
    candidates: str = "singles",
    tol: float = 1e-6,
) -> tuple[tuple[str, ...], np.ndarray]:
    """Candidate names and suspects [batch, n_candidates] of noise-free faulty readings
    [batch, n_sensors] at the linear limit: with π = Vᵀ r the fault's parity signature
    (V the left null space of the Jacobian at the unsuspended estimate, r the rows'
    residuals there), c is a suspect iff π lies in the span of c's rows of V, i.e. some
    change of c's rows alone explains the whole inconsistency (to `tol` of ‖π‖)."""
    z = np.asarray(readings, dtype=float)
    names, masks = candidate_masks(model, candidates)
    sys = _system(model)
    out = np.zeros((z.shape[0], len(names)), bool)
    with jax.enable_x64(True):
        p = {
            c: {f: jnp.asarray(v, jnp.float64) for f, v in fs.items()}
            for c, fs in (params or {}).items()
        }
        xs, rs, _, Js = _linearized(model, jnp.asarray(z, jnp.float64), p)
    rows_of = [mask[sys.row_object] for mask in masks]
    for b in range(z.shape[0]):
        V, rho = _parity_space(Js[b], 1e-9)
        pi = V.T @ (rho * rs[b])
        size = np.linalg.norm(pi)
        for j, rows in enumerate(rows_of):
            vc = V[rows]  # [k, p]
            if size == 0 or vc.shape[0] == 0:
                continue
            coef, *_ = np.linalg.lstsq(vc.T, pi, rcond=None)
            out[b, j] = np.linalg.norm(vc.T @ coef - pi) <= tol * size
    return names, out
