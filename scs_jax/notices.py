"""One line on stderr before a long first compile, so a silent wait has a reason.

A model's first `diagnose` compiles its detection and isolation kernels (seconds for a
toy, tens of seconds for the spacecraft); later calls with the same shapes reuse them.
`compiling(key, what)` wraps such a call: the first time `key` is seen in this process,
a timer prints

    scs_jax: compiling the isolation kernel for this model (first call; reused afterwards)…

if the call is still running after `DELAY` seconds (a cached or quick compile prints
nothing). Off with `SCS_JAX_NOTICES=0` or `enable(False)`; `quiet()` silences it inside
a block (the Monte Carlo progress bars say the same on their own line).
"""

from __future__ import annotations

import contextlib
import contextvars
import os
import sys
import threading
from collections.abc import Hashable, Iterator

__all__ = ["DELAY", "compiling", "enable", "quiet"]

DELAY = 2.0
"""Seconds a first call may run before its notice is printed."""

_enabled = os.environ.get("SCS_JAX_NOTICES", "1").strip().lower() not in ("0", "false", "off")
_quiet = contextvars.ContextVar("scs_jax_notices_quiet", default=False)
_seen: set = set()
_lock = threading.Lock()


def enable(on: bool = True) -> None:
    """Turn the compile notices on or off for this process."""
    global _enabled
    _enabled = bool(on)


@contextlib.contextmanager
def quiet() -> Iterator[None]:
    """No notices inside this block (this thread or task)."""
    token = _quiet.set(True)
    try:
        yield
    finally:
        _quiet.reset(token)


@contextlib.contextmanager
def compiling(key: Hashable, what: str, delay: float | None = None) -> Iterator[None]:
    """Print a notice if the first call under `key` runs past `delay` (default `DELAY`) s.

    `key` names what is compiled (model, kernel, shapes, dtype): a key seen before in
    this process is assumed compiled and prints nothing.
    """
    with _lock:
        first = key not in _seen
        _seen.add(key)
    if not (first and _enabled and not _quiet.get()):
        yield
        return
    stream = sys.stderr  # the caller's (a notebook cell's), not the timer thread's

    def say() -> None:
        print(f"scs_jax: compiling {what} (first call; reused afterwards)…", file=stream)
        stream.flush()

    timer = threading.Timer(DELAY if delay is None else delay, say)
    timer.daemon = True
    timer.start()
    try:
        yield
    finally:
        timer.cancel()
