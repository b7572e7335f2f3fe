"""The two messages of DESIGN.md's semantics, shared by every kernel.

- `select`: what a node sends one relation (sensor preference, then the lowest
  variance, the first of equal variances).
- `relation_output`: what a relation sends its target: its function of the source
  means, and the variance J diag(var) Jᵀ + Q with J from `jax.jacfwd`.

Both are elementwise in their array arguments, so the same code serves one trial
(`_mode`, vmapped) and a [batch] vector of trials per value (`_planned`).
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
from jax import Array

from ...model import Relation, SourceSpec

__all__ = ["relation_output", "select"]

Message = tuple[Array, Array, Array]  # (mean, variance, available)


def select(
    src: SourceSpec,
    sensor: Callable[[int], Message],
    message: Callable[[int], Message],
    dtype,
) -> Message:
    """The message node `src.node` sends a relation reading it.

    `sensor(i)` and `message(j)` give sensor i's reading and relation j's output.
    A chain of elementwise comparisons rather than a stack and argmin: candidates are
    few, and this keeps the XLA graph small.
    """

    def best(cands):
        m, v, a = cands[0]
        for m2, v2, a2 in cands[1:]:
            take = a2 & (~a | (v2 < v))
            m, v, a = jnp.where(take, m2, m), jnp.where(take, v2, v), a | a2
        return m, v, a

    sensors = [sensor(i) for i in src.sensors]
    others = [message(j) for j in src.relations]
    if not sensors and not others:
        return jnp.zeros((), dtype), jnp.ones((), dtype), jnp.array(False)
    if not others:
        return best(sensors)
    if not sensors:
        return best(others)
    # Sensor preference: propagation stops at a node with a usable reading.
    ms, vs, a_s = best(sensors)
    mr, vr, a_r = best(others)
    return jnp.where(a_s, ms, mr), jnp.where(a_s, vs, vr), a_s | a_r


def relation_output(rel: Relation, x: Array, v: Array) -> tuple[Array, Array]:
    """(mean, variance) of one relation for one trial; x, v: [n_sources]."""

    def f(x):
        return rel.fn(*x)

    jac = jax.jacfwd(f)(x)
    q = rel.q(*x) if callable(rel.q) else rel.q
    # Eq. 3.1: Σ_out = A Σ_in Aᵀ + Q with independent sources (a diagonal Σ_in).
    return f(x), jnp.sum(jac**2 * v) + q
