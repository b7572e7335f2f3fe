"""Timing hook for benchmarks: compile and run time of `diagnose`'s kernels.

    from scs_jax.timing import kernel_times, time_call

    kernel_times(model, readings, pfa=0.01)
    # {"detect": {"compile_s": ..., "run_s": ...}, "diagnose": {...}, "batch": 1000}
    compile_s, run_s = time_call(lambda: my_jitted(x), repeat=3)

`time_call` is the one timer of the benchmarks: the first call (compile and run) minus
the best of `repeat` later calls is the compile time, that best the run time; every
call is waited for (`jax.block_until_ready`). `kernel_times` applies it to `detect`
(the detection kernel alone) and `diagnose` (detection and isolation) for a model and
a batch of readings, so a benchmark needs no private name to time the engine.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import jax

__all__ = ["kernel_times", "time_call"]

_DETECT = ("pfa", "test", "params", "mode")  # the diagnose options detect takes


def time_call(fn: Callable[[], Any], repeat: int = 3) -> tuple[float, float]:
    """(compile_s, run_s) of `fn()`: the first call minus the best of `repeat` (>= 1)
    later calls, and that best, in seconds."""
    t0 = time.perf_counter()
    jax.block_until_ready(fn())
    first = time.perf_counter() - t0
    runs = []
    for _ in range(max(int(repeat), 1)):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        runs.append(time.perf_counter() - t0)
    best = min(runs)
    return max(first - best, 0.0), best


def kernel_times(model, readings, *, repeat: int = 3, **diagnose_kwargs: Any) -> dict[str, Any]:
    """Compile and run time of `detect` and of `diagnose` on `readings` [batch,
    n_sensors] with `diagnose_kwargs` (pfa=…, candidates=…, mode=…): {"detect":
    {"compile_s", "run_s"}, "diagnose": {...}, "batch"}. A kernel already compiled in
    this process (or loaded from the persistent cache) shows a small compile time."""
    from . import notices
    from .diagnosis import detect, diagnose

    detect_kwargs = {k: diagnose_kwargs[k] for k in _DETECT if k in diagnose_kwargs}
    out: dict[str, Any] = {"batch": int(readings.shape[0])}
    with notices.quiet():
        for name, fn in (
            ("detect", lambda: detect(model, readings, **detect_kwargs).reject),
            ("diagnose", lambda: diagnose(model, readings, **diagnose_kwargs).suspects),
        ):
            c, r = time_call(fn, repeat)
            out[name] = {"compile_s": c, "run_s": r}
    return out
