"""Input checks of `diagnose_series`, on the host before tracing: readings, inputs,
the initial state, the carry's functions (traced abstractly), and the fixed params
merged with the carried ones."""

from __future__ import annotations

from collections.abc import Mapping

import jax
import jax.numpy as jnp
import numpy as np

from .._validation import numbers as _numbers
from .._validation import validate_params as _validate_params
from ._types import Carry, Step


def _series_readings(model, readings) -> np.ndarray:
    z = np.asarray(_numbers(readings, "readings"))
    if not np.issubdtype(z.dtype, np.floating):
        z = z.astype(float)
    if z.ndim != 3 or z.shape[2] != model.n_sensors or 0 in z.shape[:2]:
        raise ValueError(
            f"readings must have shape [trajectories, steps, n_sensors={model.n_sensors}] "
            f"with at least one trajectory and one step; got {z.shape}."
        )
    inf = np.isinf(z)
    if inf.any():
        b, t, j = (int(x[0]) for x in np.nonzero(inf))
        raise ValueError(
            f"readings[{b}, {t}, {j}] (sensor {model.sensor_names[j]!r}, trajectory {b}, "
            f"step {t}) is infinite ({int(inf.sum())} in all): use NaN for a missing "
            "reading, or the sensor's range limit if it saturated."
        )
    return z


def _series_inputs(inputs, shape) -> np.ndarray | None:
    if inputs is None:
        return None
    u = np.asarray(inputs)
    if u.ndim != 3 or u.shape[:2] != shape:
        raise ValueError(
            f"inputs must have shape [trajectories, steps, n_inputs] = {(*shape, 'k')}; "
            f"got {u.shape}."
        )
    return u


def _broadcast_state(init, batch: int, dtype):
    """The initial state as [B, ...] host arrays of the readings' float dtype."""

    def leaf(x):
        a = np.asarray(x)
        if not np.issubdtype(a.dtype, np.number):
            raise ValueError(f"Carry.init leaves must be numeric arrays; got {a.dtype}.")
        if np.issubdtype(a.dtype, np.floating):
            a = a.astype(dtype)
        if a.ndim and a.shape[0] == batch:
            return a
        return np.broadcast_to(a, (batch, *a.shape)).copy()

    return jax.tree.map(leaf, init)


def _check_carry(model, carry: Carry, state, inputs, n_tests: int, dtype) -> dict:
    """Trace `params` and `update` abstractly; return the params' shape structure."""
    batch = jax.tree.leaves(state)[0].shape[0] if jax.tree.leaves(state) else None
    try:
        shapes = jax.eval_shape(carry.params, state)
    except Exception as e:  # the user's function: say where it failed
        raise ValueError(f"Carry.params(state) failed on the initial state: {e}") from e
    if not isinstance(shapes, Mapping):
        raise ValueError("Carry.params must return {component: {field: [B, ...] array}}.")
    for comp, fields in shapes.items():
        if comp not in model.component_names:
            raise ValueError(
                f"Carry.params names unknown component {comp!r}; components are "
                f"{list(model.component_names)}."
            )
        i = model.component_names.index(comp)
        for f, v in fields.items():
            if f not in model.param_fields[i]:
                raise ValueError(
                    f"Carry.params[{comp!r}] names {f!r}, which is not an array field of "
                    f"that component; per-trial fields are {list(model.param_fields[i])}."
                )
            ref = np.shape(getattr(model.components[i], f))
            if batch is not None and v.shape != (batch, *ref):
                raise ValueError(
                    f"Carry.params[{comp!r}][{f!r}] must have shape {(batch, *ref)} "
                    f"(trajectories, then the field's shape); got {v.shape}."
                )
    n = model.n_nodes
    step = Step(
        jax.ShapeDtypeStruct((batch, n), dtype),
        jax.ShapeDtypeStruct((batch, n), dtype),
        jax.ShapeDtypeStruct((batch, n_tests), bool),
        jax.ShapeDtypeStruct((batch, model.n_sensors), dtype),
        None if inputs is None else jax.ShapeDtypeStruct((batch, inputs.shape[2]), dtype),
        jax.ShapeDtypeStruct((), jnp.int32),
    )
    try:
        new = jax.eval_shape(carry.update, state, step)
    except Exception as e:
        raise ValueError(f"Carry.update(state, step) failed on the initial state: {e}") from e
    want = jax.tree.map(lambda a: (a.shape, np.dtype(a.dtype)), state)
    got = jax.tree.map(lambda a: (a.shape, np.dtype(a.dtype)), new)
    if jax.tree.structure(want) != jax.tree.structure(got) or want != got:
        raise ValueError(
            "Carry.update must return the state's structure, shapes and dtypes "
            f"(a scan carries it); state {want}, update returned {got}."
        )
    return shapes


def _merge(fixed: Mapping, carried: Mapping) -> dict:
    out = {c: dict(f) for c, f in fixed.items()}
    for comp, fields in carried.items():
        for f, v in fields.items():
            if f in out.get(comp, {}):
                raise ValueError(
                    f"params[{comp!r}][{f!r}] is given both as a fixed param and by the "
                    "carry: give it in one place."
                )
            out.setdefault(comp, {})[f] = v
    return out


def _fixed_params(model, params, batch: int) -> dict:
    """Per-trajectory fixed params {component: {field: [B, ...]}} (the same every step)."""
    return jax.tree.map(np.asarray, _validate_params(model, params, batch))
