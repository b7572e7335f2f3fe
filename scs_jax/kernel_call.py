"""Calling the family kernels (`scs_jax.flat`) jitted: the per-model arguments split into
arrays and a static part once (`fixed`), not per call as `eqx.filter_jit` does (~1.3 ms
a call on the spacecraft's ~160 table leaves, as much as a 500-trial block's work)."""

from __future__ import annotations

import concurrent.futures
import contextlib
import contextvars
import gc
import os
import threading
from collections.abc import Callable, Iterable
from typing import NamedTuple

import equinox as eqx
import jax
import numpy as np
from jax import lax

from .consistency import AbstractConsistencyTest
from .flat import Args

__all__ = [
    "CPU_OPTIONS",
    "THREADS",
    "Fixed",
    "cache_size",
    "compile_ahead",
    "fixed",
    "gc_paused",
    "in_background",
    "in_threads",
    "run",
    "threads",
]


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


_gc_pauses = [0, False]  # pauses under way, whether the collector ran before the first
_gc_lock = threading.Lock()


@contextlib.contextmanager
def gc_paused():
    """Python's cyclic garbage collector paused (then restored as it was; nested and
    concurrent pauses end with the last): tracing a kernel allocates objects by the
    hundred thousand, and the collections that set off scan the whole heap. Measured
    on the spacecraft's first calls (singles, then pairs): 3 full and 26 middle
    collections, 0.55 s."""
    with _gc_lock:
        if not _gc_pauses[0]:
            _gc_pauses[1] = gc.isenabled()
            gc.disable()
        _gc_pauses[0] += 1
    try:
        yield
    finally:
        with _gc_lock:
            _gc_pauses[0] -= 1
            if not _gc_pauses[0] and _gc_pauses[1]:
                gc.enable()


def in_background(fn: Callable, *args, **kwargs) -> concurrent.futures.Future:
    """fn(*args, **kwargs) on a thread of its own (not `in_threads`' pool, whose
    workers it would hold up), in a copy of this thread's context: its Future."""
    future: concurrent.futures.Future = concurrent.futures.Future()
    context = contextvars.copy_context()

    def work():
        try:
            future.set_result(context.run(fn, *args, **kwargs))
        except BaseException as e:  # re-raised by future.result()
            future.set_exception(e)

    threading.Thread(target=work, name="scs_jax-compile", daemon=True).start()
    return future


def cache_size() -> int:
    """Compiled family kernels in this process (for tests of recompilation)."""
    return _jitted._cache_size() + _jitted_cpu._cache_size()


THREADS: int | None = None
"""Blocks of trials run at once (`in_threads`). None: one per CPU core when JAX runs on
the CPU, one on an accelerator (whose calls already overlap by asynchronous dispatch)."""

_pool: list = [None, 0, 0]  # executor, its workers, the process that started it
_pool_lock = threading.Lock()


def threads() -> int:
    """Blocks of trials run at once: `THREADS`, or the default it documents."""
    if THREADS is not None:
        return max(1, int(THREADS))
    if jax.default_backend() != "cpu":
        return 1
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def in_threads(fn: Callable, items: Iterable) -> list:
    """[fn(x) for x in items], dispatched from `threads()` threads where that is more
    than one. `fn` should return without waiting for its result (JAX dispatches
    asynchronously): each thread dispatches its share of the items, then waits for them.
    This thread takes a share too.

    XLA:CPU runs one call's small fusions on all cores with a lot of waiting between
    them; calls dispatched from two threads run side by side. Measured on these 2 cores
    (spacecraft kernel, 20 blocks of 512, one process, 15 rounds, medians): 1.41 µs
    per trial from two threads against 1.83 from one. Each thread takes every k-th
    item; handing out one item at a time gained less (1.81). The first item is
    dispatched here before the other threads start (it may compile; two threads would
    compile it twice); they run in copies of this thread's context (`notices.quiet`
    holds there).
    """
    items = list(items)
    if not items:
        return []
    with gc_paused():  # the first item may trace and compile
        first = fn(items[0])
    n = threads()
    k = min(n, len(items))
    if k < 2:
        return [first, *(fn(x) for x in items[1:])]
    workers = n - 1
    with _pool_lock:
        # A forked child (a process pool's worker) has the executor but not its threads.
        if _pool[1:] != [workers, os.getpid()]:
            if _pool[0] is not None and _pool[2] == os.getpid():
                _pool[0].shutdown(wait=False)
            pool = concurrent.futures.ThreadPoolExecutor(workers, thread_name_prefix="scs_jax")
            _pool[:] = [pool, workers, os.getpid()]
        pool = _pool[0]

    def share(part):
        return jax.block_until_ready([fn(x) for x in part])

    out = [None] * len(items)
    out[0] = first  # compiled here, before any other thread calls fn
    futures = [pool.submit(contextvars.copy_context().run, share, items[i::k]) for i in range(1, k)]
    out[k::k] = share(items[k::k])
    for i, f in enumerate(futures, 1):
        out[i::k] = f.result()
    return out
