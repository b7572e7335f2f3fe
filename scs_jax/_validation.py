"""The package's shared input checks, before any tracing: the one tracer check, value
checks that name the argument, the computation's dtype, and per-trial params against a
model. Every layer validates with these; a traced value is never checked."""

from __future__ import annotations

import functools
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

if TYPE_CHECKING:
    from .model import CompiledModel


def traced(x) -> bool:
    """Whether `x` is a JAX tracer (inside jit / grad / vmap): the one tracer check of
    the package's validation (its value cannot be checked there)."""
    return isinstance(x, jax.core.Tracer)


def concrete(x) -> np.ndarray | None:
    """`x` as a NumPy array, or None when it is traced (then it cannot be checked)."""
    return None if traced(x) else np.asarray(x)


def check(name: str, x, ok, expected: str) -> None:
    """ValueError naming `name` unless `ok(value)` holds everywhere (concrete `x` only)."""
    v = concrete(x)
    if v is None:
        return
    good = np.broadcast_to(ok(v), v.shape)
    if not good.all():
        raise ValueError(f"{name} must {expected}; got {v[~good].flat[0].item()!r}")


def check_pfa(x, name="pfa", closed=False):
    """A probability in (0, 1), or [0, 1] when `closed`."""
    if closed:
        check(name, x, lambda v: (v >= 0) & (v <= 1), "lie in [0, 1]")
    else:
        check(name, x, lambda v: (v > 0) & (v < 1), "lie in (0, 1)")


def check_dof(dof):
    check("dof", dof, lambda v: (v >= 1) & np.isfinite(v), "be finite and at least 1")


def check_lam(lam):
    check("lam", lam, lambda v: v >= 0, "be non-negative (+inf allowed)")


def check_costs(c1, c2):
    for name, c in (("c1", c1), ("c2", c2)):
        check(name, c, lambda v: (v >= 0) & np.isfinite(v), "be finite and non-negative")
    v1, v2 = concrete(c1), concrete(c2)
    if v1 is not None and v2 is not None and np.any((v1 == 0) & (v2 == 0)):
        raise ValueError("c1 and c2 must not both be zero; the FOM would be undefined")


def check_index(j, m: int):
    v = concrete(j)
    if v is None:
        return
    if v.ndim != 0 or not np.issubdtype(v.dtype, np.integer):
        raise ValueError(f"j must be an integer scalar index; got {v!r}")
    if not 0 <= v < m:
        raise ValueError(f"j must index one of the {m} values, 0 <= j < {m}; got {int(v)}")


def result_dtype(*xs) -> np.dtype:
    """The floating dtype of the computation: the widest floating input, else the default."""

    def weak(x):  # Python numbers, also once traced, defer to the other inputs
        return getattr(getattr(x, "aval", x), "weak_type", False)

    floats = [
        x.dtype
        for x in xs
        if jnp.issubdtype(getattr(x, "dtype", int), jnp.floating) and not weak(x)
    ]
    dtype = functools.reduce(np.promote_types, floats) if floats else np.dtype(float)
    return jax.dtypes.canonicalize_dtype(dtype)


def validate_params(model: CompiledModel, params, batch: int) -> dict:
    params = {} if params is None else params
    if not isinstance(params, Mapping):
        raise TypeError(
            "params must be a mapping {component: {field: [batch, ...]}}; got "
            f"{type(params).__name__}."
        )
    out = {}
    for name, fields in params.items():
        if name not in model.component_names:
            raise ValueError(
                f"params names unknown component {name!r}; components are "
                f"{list(model.component_names)}."
            )
        if not isinstance(fields, Mapping):
            raise TypeError(
                f"params[{name!r}] must be a mapping {{field: [batch, ...]}}; got "
                f"{type(fields).__name__}."
            )
        i = model.component_names.index(name)
        out[name] = {}
        for f, v in fields.items():
            if f not in model.param_fields[i]:
                raise ValueError(
                    f"params[{name!r}] names {f!r}, which is not an array field of that "
                    f"component; per-trial fields are {list(model.param_fields[i])}."
                )
            where = f"params[{name!r}][{f!r}]"
            v = numbers(v, where)
            ref = np.shape(getattr(model.components[i], f))
            if v.shape != (batch, *ref):
                raise ValueError(
                    f"{where} must have shape {(batch, *ref)} "
                    f"(batch, then the field's shape); got {v.shape}."
                )
            if not traced(v):
                finite = np.isfinite(np.asarray(v)).reshape(batch, -1).all(axis=1)
                if not finite.all():
                    t = int(np.flatnonzero(~finite)[0])
                    raise ValueError(
                        f"{where} is not finite in trial {t} ({np.asarray(v)[t]!r}; "
                        f"{int((~finite).sum())} trial(s) in all): a component's field must "
                        "be a finite number in every trial; fix those trials or diagnose "
                        "them apart."
                    )
            out[name][f] = v
    return out


def numbers(v, where: str) -> Array:
    """`v` as a JAX array of real numbers; TypeError naming `where` otherwise."""
    if not isinstance(v, jax.Array | np.ndarray):
        try:
            v = np.asarray(v)
        except (TypeError, ValueError) as e:  # ragged lists and the like
            raise TypeError(f"{where} must be an array of real numbers; {e}") from None
    kind = np.dtype(v.dtype).kind
    if jnp.issubdtype(v.dtype, jnp.floating) and jnp.finfo(v.dtype).bits < 32:
        raise ValueError(
            f"{where} are {np.dtype(v.dtype).name}: too coarse for the statistics (1/σ² "
            "overflows); give float32 or float64."
        )
    if kind not in "biuf":
        raise TypeError(
            f"{where} must be real numbers (float32 or float64; NaN = missing where that "
            f"is allowed); got dtype {np.dtype(v.dtype).name}."
        )
    # device_put, not jnp.asarray: that compiles an identity kernel per new shape.
    return v if isinstance(v, jax.Array) else jax.device_put(v)


_SEED_RANGE = (-(2**63), 2**63)  # what `jax.random.PRNGKey` accepts


def count(name: str, value: Any, minimum: int) -> int:
    """`value` as an int >= `minimum` (Python or NumPy integer, not bool), else raise."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer):
        raise TypeError(f"{name} must be an integer; got {value!r} ({type(value).__name__}).")
    if value < minimum:
        raise ValueError(f"{name} must be >= {minimum}; got {value!r}.")
    return int(value)


def seed(seed: Any) -> int:
    """`seed` as an int that `jax.random.PRNGKey` accepts, else raise."""
    lo, hi = _SEED_RANGE
    if isinstance(seed, bool | np.bool_) or not isinstance(seed, int | np.integer):
        raise TypeError(f"seed must be an integer; got {seed!r} ({type(seed).__name__}).")
    if not lo <= seed < hi:
        raise ValueError(f"seed must lie in [-2**63, 2**63); got {seed!r}.")
    return int(seed)
