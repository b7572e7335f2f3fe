"""Calling the family kernels (`_kernels`) jitted: the per-model arguments split into
arrays and a static part once (`fixed`), not per call as `eqx.filter_jit` does (~1.3 ms
a call on the spacecraft's ~160 table leaves, as much as a 500-trial block's work)."""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import equinox as eqx
import jax
import numpy as np
from jax import lax

from ...consistency import AbstractConsistencyTest
from ...runtime import gc_paused
from ._kernels import Args

__all__ = ["CPU_OPTIONS", "Fixed", "cache_size", "compile_ahead", "fixed", "run"]


class _Static:
    """A pytree's structure and non-array leaves: hashable and compared by value (a
    rebuilt model's equal tables hit the same compiled kernel), its hash computed once."""

    __slots__ = ("_hash", "leaves", "treedef")

    def __init__(self, treedef, leaves: tuple):
        self.treedef, self.leaves = treedef, leaves
        self._hash = hash((treedef, leaves))

    def __hash__(self) -> int:
        return self._hash

    def __eq__(self, other) -> bool:
        return self is other or (
            isinstance(other, _Static)
            and self._hash == other._hash
            and self.treedef == other.treedef
            and self.leaves == other.leaves
        )


def _split(tree) -> tuple[list, _Static]:
    leaves, treedef = jax.tree.flatten(tree)
    arrays = [x if eqx.is_array(x) else None for x in leaves]
    return arrays, _Static(treedef, tuple(None if eqx.is_array(x) else x for x in leaves))


def _join(arrays, static: _Static):
    leaves = [a if s is None else s for a, s in zip(arrays, static.leaves, strict=True)]
    return jax.tree.unflatten(static.treedef, leaves)


class _Slot(NamedTuple):
    """Where a packed array leaf lies: `Fixed.arrays[dtype][offset : offset + size]`."""

    dtype: str
    offset: int
    shape: tuple[int, ...]


class Fixed(NamedTuple):
    """A kernel's per-model arguments (program, kinds, fields, sigma, trial index,
    n_nodes): array leaves packed into one flat device array per dtype, the rest (and
    the `_Slot` of each array) static. A handful of arguments instead of ~160: each
    argument costs the dispatch a few µs."""

    arrays: dict
    static: _Static


def fixed(prog, kinds, fields, sigma, index: tuple, n_nodes: int) -> Fixed:
    """The per-model arguments of `detect` / `isolate` / `detect_isolate`, packed once."""
    leaves, treedef = jax.tree.flatten((prog, kinds, fields, sigma, index, n_nodes))
    packs: dict[str, list[np.ndarray]] = {}
    static = []
    for x in leaves:
        if not eqx.is_array(x):
            static.append(x)
            continue
        a = np.asarray(x)
        parts = packs.setdefault(a.dtype.str, [])
        static.append(_Slot(a.dtype.str, sum(p.size for p in parts), a.shape))
        parts.append(a.ravel())
    arrays = {k: jax.device_put(np.concatenate(v)) for k, v in packs.items()}
    return Fixed(arrays, _Static(treedef, tuple(static)))


def _unpack(arrays: dict, static: _Static):
    def leaf(s):
        if not isinstance(s, _Slot):
            return s
        size = int(np.prod(s.shape))
        # lax, not jnp indexing: ~370 leaves, each traced once per compile.
        part = lax.slice(arrays[s.dtype], (s.offset,), (s.offset + size,))
        return lax.reshape(part, s.shape)

    return jax.tree.unflatten(static.treedef, [leaf(s) for s in static.leaves])


def _call(fn, fixed_static, test_static, fixed_arrays, test_arrays, readings, params, table):
    prog, kinds, fields, sigma, index, n_nodes = _unpack(fixed_arrays, fixed_static)
    test = _join(test_arrays, test_static)
    return fn(prog, Args(kinds, fields, sigma, readings, params, index, test, table, n_nodes))


# XLA:CPU's older loop emitters, not its MLIR fusion emitters: the kernels are many
# small elementwise fusions, which the older emitters compile much faster. Measured
# (float32, in one process, jax 0.10.1): the spacecraft's kernel compiles in 3.0 vs 3.7 s
# (2.5-2.8 vs 3.6-3.8 s with tiles) at the same speed; with pairs 3.8 vs 4.8 s and
# 8.1 vs 7.4 us per trial; a 999-object chain 1.1 vs 1.8 s and 48 vs 55 us; a
# 1,000-object tree 4.5 vs 6.4 s and 75 vs 67 us.
CPU_OPTIONS = {"xla_cpu_use_fusion_emitters": False}
_STATIC = (0, 1, 2)
_jitted = jax.jit(_call, static_argnums=_STATIC)
_jitted_cpu = jax.jit(_call, static_argnums=_STATIC, compiler_options=CPU_OPTIONS)


_last_test: tuple = (None, None, None)  # test, its arrays, its static part (rebound whole)


def _jit_args(fn: Callable, fix: Fixed, readings, params, test: AbstractConsistencyTest, table):
    """(the jitted `_call`, its arguments) for fn on a block of trials."""
    global _last_test
    hit = _last_test
    if hit[0] is not test:  # a diagnose call's blocks share one test: split it once
        hit = _last_test = (test, *_split(test))
    _, test_arrays, test_static = hit
    jitted = _jitted_cpu if jax.default_backend() == "cpu" else _jitted
    return jitted, (fn, fix.static, test_static, fix.arrays, test_arrays, readings, params, table)


def run(fn: Callable, fix: Fixed, readings, params, test: AbstractConsistencyTest, table):
    """fn (`detect`, `isolate` or `detect_isolate`) jitted on a block of trials."""
    jitted, args = _jit_args(fn, fix, readings, params, test, table)
    return jitted(*args)


def compile_ahead(fn: Callable, fix: Fixed, readings, params, test, table) -> None:
    """Compile `run`'s kernel for a block like this one without running it: the compiled
    kernel lands in the jit's cache, so a later `run` on blocks of the same shapes
    starts at once."""
    jitted, args = _jit_args(fn, fix, readings, params, test, table)
    with gc_paused():
        jitted.trace(*args).lower().compile()


def cache_size() -> int:
    """Compiled family kernels in this process (for tests of recompilation)."""
    return _jitted._cache_size() + _jitted_cpu._cache_size()
