"""How the kernels run on the host: blocks of trials dispatched from one thread per CPU
core (`THREADS`, `in_threads`), a compile on a thread of its own (`in_background`), and
Python's garbage collector paused while kernels are traced (`gc_paused`)."""

from __future__ import annotations

import concurrent.futures
import contextlib
import contextvars
import gc
import os
import threading
from collections.abc import Callable, Iterable

import jax

__all__ = ["THREADS", "gc_paused", "in_background", "in_threads", "threads"]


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
    """`fn(*args, **kwargs)` on a thread of its own (not `in_threads`' pool, whose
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
