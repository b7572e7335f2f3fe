"""JAX's persistent compilation cache, on by default for scs_jax's kernels.

The spacecraft kernels take tens of seconds to compile; with the cache a later process
loads them from disk instead. Importing scs_jax changes no JAX setting. The first
`diagnose` / `detect` / `diagnose_series` call of a process runs `default_cache()`:

- if JAX already has a cache directory (`jax.config.update("jax_compilation_cache_dir",
  ...)` or the `JAX_COMPILATION_CACHE_DIR` variable), that one is used, untouched;
- else, unless ``SCS_JAX_CACHE=0`` (the opt-out), the cache goes to ``$SCS_JAX_CACHE``
  if set to a path, else ``$XDG_CACHE_HOME/scs_jax/jax`` (``~/.cache/scs_jax/jax``).

Delete that directory to drop the cache. A script can choose the place itself, before
its first kernel compiles:

    from scs_jax.jaxconfig import configure

    configure("/scratch/jax-cache")

One known false alarm comes with the cache on CPUs with AVX-512 (jax-ml/jax#38445).
There XLA compiles with two LLVM *tuning* attributes added to the host's features,
``+prefer-no-gather`` and ``+prefer-no-scatter`` (IrCompiler::build_target_machine adds
them whenever the host has ``+avx512*``: gathers and scatters are slow there). They
are cost-model hints, not instructions: the host's feature list never has them. When a
later process loads the executable, XLA's loader (cpu_aot_loader.cc) compares the two
lists and logs, at C++ ERROR level, for each of them::

    E cpu_aot_loader.cc:195] Loading XLA:CPU AOT result. Target machine feature
    +prefer-no-gather is not  supported on the host machine. [...] This could lead to
    execution errors such as SIGILL.

What we checked (jaxlib 0.10.1): the log is all the check does; the executable loads
and runs (a cache hit, no recompilation, the same results), and newer XLA skips
``prefer-`` and ``fast-`` features in this check for exactly this reason. The lines
are written by absl from C++ to file descriptor 2, so Python's `logging` and
`warnings` filters cannot see them, and `TF_CPP_MIN_LOG_LEVEL` is read only when
jaxlib is imported (before `configure` can run) and would hide every C++ error.
`configure` therefore drops just those lines: while a cached executable is loaded,
file descriptor 2 goes to a temporary file, and afterwards every line except a
``cpu_aot_loader`` line about a ``+prefer-*`` / ``+fast-*`` feature is written back.
A real instruction-set mismatch (e.g. ``+avx512f`` missing on the host: a cache
directory shared with a different CPU, where SIGILL is a real risk) is still printed.
Do not share one cache directory between machines with different CPUs.
"""

from __future__ import annotations

import functools
import os
import re
import sys
import tempfile
import threading
from pathlib import Path

__all__ = ["cache_path", "configure", "default_cache"]

# The loader's false alarm for an LLVM tuning attribute (see the module docstring).
_TUNING_FEATURE_LOG = re.compile(
    rb"cpu_aot_loader\.cc:\d+\] Loading XLA:CPU AOT result\. "
    rb"Target machine feature \+(?:prefer|fast)-[\w-]+ is not"
)
_stderr_lock = threading.Lock()


def _without_tuning_feature_logs(load):
    """`load` with the loader's tuning-attribute lines dropped from what it writes to fd 2."""

    @functools.wraps(load)
    def quiet_load(*args, **kwargs):
        with _stderr_lock, tempfile.TemporaryFile() as log:
            sys.stderr.flush()
            saved = os.dup(2)
            os.dup2(log.fileno(), 2)
            try:
                return load(*args, **kwargs)
            finally:
                os.dup2(saved, 2)
                os.close(saved)
                log.seek(0)
                lines = log.read().splitlines(keepends=True)
                kept = b"".join(line for line in lines if not _TUNING_FEATURE_LOG.search(line))
                if kept:
                    os.write(2, kept)

    quiet_load.drops_tuning_feature_logs = True
    return quiet_load


def cache_path() -> Path | None:
    """Where `default_cache` puts the cache; None when ``SCS_JAX_CACHE=0`` opts out."""
    env = os.environ.get("SCS_JAX_CACHE", "").strip()
    if env.lower() in ("0", "false", "off", "no"):
        return None
    if env and env.lower() not in ("1", "true", "on", "yes"):
        return Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "scs_jax" / "jax"


_defaulted = False


def default_cache() -> None:
    """Turn the persistent cache on, once per process, unless JAX has one or the user
    opted out (module docstring). Called by scs_jax's entry points."""
    global _defaulted
    if _defaulted:
        return
    _defaulted = True
    import jax

    if jax.config.jax_compilation_cache_dir:
        _quiet_loader()
        return
    path = cache_path()
    if path is not None:
        configure(path)


def configure(cache_dir: str | os.PathLike | None = None) -> None:
    """Keep compiled XLA kernels on disk between runs (JAX's persistent compilation cache).

    Args:
        cache_dir: where the compiled kernels go. Default: `JAX_COMPILATION_CACHE_DIR`
            if set (the Makefile sets ``.cache/jax``), else `cache_path()`
            (``~/.cache/scs_jax/jax``).

    Also drops XLA's false-alarm log lines about the ``+prefer-no-gather`` /
    ``+prefer-no-scatter`` tuning attributes when a cached kernel is loaded on a CPU
    with AVX-512 (jax-ml/jax#38445; what was checked is in this module's docstring).
    Process-wide and idempotent; call it before the first kernel compiles.
    """
    import jax

    path = cache_dir or os.environ.get("JAX_COMPILATION_CACHE_DIR") or cache_path()
    path = Path(path) if path else Path.home() / ".cache" / "scs_jax" / "jax"
    jax.config.update("jax_compilation_cache_dir", str(path))
    _quiet_loader()


def _quiet_loader() -> None:
    from jax._src import compilation_cache

    load = compilation_cache.get_executable_and_time
    if not getattr(load, "drops_tuning_feature_logs", False):
        compilation_cache.get_executable_and_time = _without_tuning_feature_logs(load)
