"""A plain per-trial reference of the SCS semantics: the engine's test oracle and speed baseline.

One trial and one suspension at a time, read next to the thesis's Fig. 8 (SPEC.md §7):

    0. place sensor data into the model
    1. propagate values and variances forward and backward
    2. check every node for consistency
    3. if a fault is detected: for each candidate, suspend it, propagate, check;
       if every node is consistent, it is a suspect

Python loops and NumPy float64 throughout; no jit, no vmap. It shares with the engine
only the declared objects (components and their `relations()`, sensors, groups, names)
and the candidate list. Message sources are re-derived here from the components and
sensors (DESIGN.md "Semantics"), evaluated on demand in dependency order, and Jacobians
come from central finite differences rather than `jax.jacfwd`, so both the engine's
schedule and its derivatives are checked independently.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from typing import Any, NamedTuple

import equinox as eqx
import jax
import numpy as np
import scipy.stats

from ..consistency import ChiSquare, FixedThreshold, Percent
from ..diagnosis import DEFAULT_PFA
from ..model import CompiledModel
from ..suspensions import candidate_masks

__all__ = ["Diagnosis", "NodeStats", "Value", "diagnose", "propagate"]

FD_STEP = 6e-6  # central-difference step relative to max(1, |x|): ≈ ε^(1/3), the optimum
EXACT_TOL = 64  # exact values may differ by this many ulps (of max(1, |z|)) and still agree
EPS = float(np.finfo(np.float64).eps)


class Value(NamedTuple):
    """One value at a node: a sensor reading or a relation's message."""

    value: float
    variance: float
    origin: str  # "sensor <name>" or the relation, "<component>: <sources> -> <target>"


class NodeStats(NamedTuple):
    """Per-node results of the unsuspended run, [batch, n_nodes] each."""

    reject: np.ndarray
    statistic: np.ndarray
    dof: np.ndarray
    threshold: np.ndarray
    estimate: np.ndarray
    variance: np.ndarray


class Diagnosis(NamedTuple):
    """The engine's `Diagnosis`, as NumPy arrays: detected [B], suspects [B, K], isolated [B]."""

    detected: np.ndarray
    suspects: np.ndarray
    isolated: np.ndarray
    nodes: NodeStats
    candidate_names: tuple[str, ...]
    node_names: tuple[str, ...]

    def suspect_names(self, trial: int) -> list[str]:
        return [n for n, s in zip(self.candidate_names, self.suspects[trial], strict=True) if s]


def _call(fn, x: list[float]) -> float:
    return float(fn(*x))


def _jacobian(fn, x: list[float]) -> list[float]:
    """∂fn/∂x_i by central differences, step h = FD_STEP · max(1, |x_i|)."""
    jac = []
    for i, xi in enumerate(x):
        h = FD_STEP * max(1.0, abs(xi))
        up, down = list(x), list(x)
        up[i], down[i] = xi + h, xi - h
        jac.append((_call(fn, up) - _call(fn, down)) / (up[i] - down[i]))
    return jac


class _Trial:
    """One trial: the components with its parameters, their relations, its readings, and
    the relation evaluations (mean, Jacobian, Q by source values) its suspensions share."""

    def __init__(self, model: CompiledModel, readings, params: Mapping | None = None):
        comps = list(model.components)
        for name, fields in (params or {}).items():  # this trial's component fields
            i = model.component_names.index(name)
            for field, value in fields.items():
                comps[i] = eqx.tree_at(
                    lambda c, f=field: getattr(c, f), comps[i], np.asarray(value, dtype=float)
                )
        self.names, self.n_nodes = [c.name for c in comps], len(model.node_names)
        self.node = {name: v for v, name in enumerate(model.node_names)}
        # 0. Place sensor data: (sensor, node, reading) for the finite readings (NaN = absent).
        sigma = np.asarray(model.sensor_sigma, dtype=float)
        self.sensed = [
            (s, model.sensor_node[s], Value(float(z), float(sigma[s]) ** 2, f"sensor {name}"))
            for s, (name, z) in enumerate(zip(model.sensor_names, readings, strict=True))
            if np.isfinite(z)
        ]
        # Every relation of every component, in declaration order, and those into each node.
        self.relations = [(c, r) for c, comp in enumerate(comps) for r in comp.relations()]
        self.into: list[list[int]] = [[] for _ in range(self.n_nodes)]
        for k, (_, r) in enumerate(self.relations):
            self.into[self.node[r.target]].append(k)
        self.cache: dict[tuple, tuple] = {}

    def evaluate(self, k: int, x: list[float]) -> tuple[float, list[float], float]:
        """Relation k at source values x: (mean, ∂fn/∂x, Q)."""
        if (k, *x) not in self.cache:
            rel = self.relations[k][1]
            with jax.enable_x64(True):  # relation functions written with jnp: float64
                q = _call(rel.q, x) if callable(rel.q) else float(rel.q)
                self.cache[(k, *x)] = _call(rel.fn, x), _jacobian(rel.fn, x), q
        return self.cache[(k, *x)]

    def values(self, suspended) -> list[list[Value]]:
        """Steps 0–1 of Fig. 8 under one suspension; see `propagate`."""
        relations, into = self.relations, self.into
        suspended = np.asarray(suspended, dtype=bool).tolist()
        comp_off, sensor_off = suspended[: len(self.names)], suspended[len(self.names) :]
        sensed: list[list[Value]] = [[] for _ in range(self.n_nodes)]
        for s, v, reading in self.sensed:  # a suspended sensor's reading is ignored
            if not sensor_off[s]:
                sensed[v].append(reading)
        messages: dict[int, Value | None] = {}

        def lowest(values):  # the first of equal variances wins
            return min(values, key=lambda m: m.variance, default=None)

        def node_to(u: int, reader: int, path: tuple[int, ...]) -> Value | None:
            """What node u sends a relation of component `reader`: sensor preference,
            else the best message from another component (never back into its source)."""
            if sensed[u]:
                return lowest(sensed[u])
            others = (message(k, path) for k in into[u] if relations[k][0] != reader)
            return lowest(m for m in others if m is not None)

        def message(k: int, path: tuple[int, ...] = ()) -> Value | None:
            """Relation k's message to its target (None: unavailable), sources first."""
            if k in messages:
                return messages[k]
            if k in path:
                loop = " => ".join(self.label(j) for j in (*path[path.index(k) :], k))
                raise ValueError(f"Propagation loop: {loop}")
            c, rel = relations[k]
            if comp_off[c]:  # no information passes through a suspended component
                messages[k] = None
                return None
            sources = [node_to(self.node[u], c, (*path, k)) for u in rel.sources]
            if any(s is None for s in sources):
                messages[k] = None
                return None
            mean, jac, q = self.evaluate(k, [s.value for s in sources])
            # Eq. 3.1: Σ_out = A Σ_in Aᵀ + Q, independent sources.
            variance = sum(j**2 * s.variance for j, s in zip(jac, sources, strict=True)) + q
            messages[k] = Value(mean, variance, self.label(k))
            return messages[k]

        for k in range(len(relations)):
            message(k)
        return [
            sensed[v] + [messages[k] for k in into[v] if messages[k] is not None]
            for v in range(self.n_nodes)
        ]

    def label(self, k: int) -> str:
        c, rel = self.relations[k]
        return f"{self.names[c]}: {', '.join(rel.sources)} -> {rel.target}"


def propagate(
    model: CompiledModel,
    readings: np.ndarray,
    suspended: np.ndarray,
    params: Mapping[str, Mapping[str, Any]] | None = None,
) -> list[list[Value]]:
    """The values at every node for one trial under one suspension (steps 0–1 of Fig. 8).

    Args:
        readings: [n_sensors]; NaN = missing.
        suspended: [n_objects] bool, components then sensors.
        params: this trial's component fields, {component: {field: value}}.

    Returns, per node: its unsuspended finite sensor readings (declaration order), then
    every available relation message into it (declaration order).
    """
    return _Trial(model, readings, params).values(suspended)


def node_wls(values: list[Value]) -> tuple[float, float, float]:
    """(x̂, var x̂, D) at one node (SPEC §1, H = 1); exact values (σ² = 0) fix x̂.

    Exact values that disagree (by more than rounding) give D = inf. No values: x̂ is
    unknown (NaN, variance inf).
    """
    exact = [v.value for v in values if v.variance == 0]
    noisy = [(v.value, 1.0 / v.variance) for v in values if v.variance != 0]
    if not values:
        return np.nan, np.inf, 0.0
    if exact:
        x_hat, var_hat = sum(exact) / len(exact), 0.0
    else:
        w_sum = sum(w for _, w in noisy)
        x_hat, var_hat = sum(w * z for z, w in noisy) / w_sum, 1.0 / w_sum
    d = sum(w * (z - x_hat) ** 2 for z, w in noisy)
    tol = EXACT_TOL * EPS * max([1.0] + [abs(z) for z in exact])
    if len(exact) >= 2 and max(exact) - min(exact) > tol:
        d = np.inf
    return x_hat, var_hat, d


@functools.cache
def _chi2_threshold(pfa: float, dof: int) -> float:
    return float(scipy.stats.chi2.isf(pfa, dof))  # Eq. 2.13


def check(values: list[list[Value]], test) -> list[tuple]:
    """Step 2 of Fig. 8: per node (reject, statistic, dof, threshold, x̂, var x̂)."""
    if not isinstance(test, ChiSquare | FixedThreshold | Percent):
        raise ValueError(f"test must be ChiSquare, FixedThreshold or Percent; got {test!r}.")
    param = test.pfa if isinstance(test, ChiSquare) else test.threshold_value
    param = np.broadcast_to(np.asarray(param, dtype=float), (len(values),)).tolist()
    out = []
    for v, vals in enumerate(values):
        dof = max(len(vals) - 1, 0)
        x_hat, var_hat, d = node_wls(vals)
        z = [u.value for u in vals]
        spread = max(z) - min(z) if len(z) >= 2 else 0.0
        if isinstance(test, ChiSquare):
            stat, thr = d, _chi2_threshold(param[v], max(dof, 1))
        elif isinstance(test, FixedThreshold):
            stat, thr = spread, param[v]
        else:  # Percent: 100 · range / |plain mean|
            mean = abs(sum(z) / len(z)) if z else 0.0
            stat = 100 * spread / mean if mean > 0 else (np.inf if spread > 0 else 0.0)
            thr = param[v]
        if dof >= 1 and np.isnan(stat):  # a NaN value or overflow: the node rejects
            stat = np.inf
        out.append((dof >= 1 and stat > thr, stat, dof, thr, x_hat, var_hat))
    return out


def _pfa_vector(model: CompiledModel, pfa) -> np.ndarray:
    """Per-node P(FA), validated as the engine validates it (input handling, not
    semantics: the oracle shares it)."""
    from ..diagnosis import pfa_vector as validated

    return np.broadcast_to(validated(model, pfa), (model.n_nodes,)).astype(float)


def diagnose(
    model: CompiledModel,
    readings: np.ndarray,
    *,
    pfa=None,
    test=None,
    candidates="singles",
    params: Mapping[str, Mapping[str, Any]] | None = None,
) -> Diagnosis:
    """Fig. 8 for each trial of readings [batch, n_sensors], one trial and one candidate at a time.

    Arguments as `scs_jax.diagnose`; `test` is a `ChiSquare`, `FixedThreshold` or
    `Percent` whose parameters are read and re-implemented here in NumPy/SciPy.
    """
    readings = np.asarray(readings, dtype=float)
    if pfa is not None and test is not None:
        raise ValueError("Give either pfa (for the chi-square test) or test, not both.")
    if test is None:
        test = ChiSquare(_pfa_vector(model, DEFAULT_PFA if pfa is None else pfa))
    names, masks = candidate_masks(model, candidates)
    nothing = np.zeros(model.n_objects, dtype=bool)
    params = params or {}
    batch = readings.shape[0]
    detected = np.zeros(batch, dtype=bool)
    suspects = np.zeros((batch, len(names)), dtype=bool)
    nodes = []
    for b in range(batch):
        here = {c: {f: np.asarray(v)[b] for f, v in fs.items()} for c, fs in params.items()}
        trial = _Trial(model, readings[b], here)
        nominal = check(trial.values(nothing), test)
        nodes.append(nominal)
        detected[b] = any(row[0] for row in nominal)
        if detected[b]:
            for i, mask in enumerate(masks):
                under = check(trial.values(mask), test)
                suspects[b, i] = not any(row[0] for row in under)
    cols = np.array(nodes, dtype=object).reshape(batch, model.n_nodes, 6)
    dtypes = (bool, float, np.int32, float, float, float)
    stats = NodeStats(*(cols[..., j].astype(t) for j, t in enumerate(dtypes)))
    return Diagnosis(detected, suspects, suspects.any(axis=1), stats, names, model.node_names)
