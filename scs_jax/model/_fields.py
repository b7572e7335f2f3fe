"""A component's array fields replaced trial by trial, and a model's floats at one dtype."""

from __future__ import annotations

from collections.abc import Mapping

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import Array

from ._components import AbstractComponent

__all__ = ["cast", "with_fields"]


def with_fields(component: AbstractComponent, fields: Mapping[str, Array]) -> AbstractComponent:
    """The component with some array fields replaced (per-trial parameters)."""
    if not fields:
        return component
    keys = tuple(fields)
    return eqx.tree_at(
        lambda c: tuple(getattr(c, k) for k in keys), component, tuple(fields[k] for k in keys)
    )


def cast(tree, dtype):
    """Every floating leaf (and Python float) of `tree` as `dtype`."""

    def leaf(x):
        if isinstance(x, float) or (hasattr(x, "dtype") and jnp.issubdtype(x.dtype, jnp.floating)):
            return jnp.asarray(x, dtype)
        return x

    return jax.tree.map(leaf, tree)
