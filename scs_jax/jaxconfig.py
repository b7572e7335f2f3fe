"""Process-wide JAX settings for the command line and benchmarks (never on import).

`configure()` turns on JAX's persistent compilation cache: the spacecraft kernels take
tens of seconds to compile, and a later process loads them from disk instead. The
package never calls it on import (a library should not change a user's JAX settings);
`scs-jax` calls it, and a script can:

    from scs_jax.jaxconfig import configure

    configure()                      # or configure("/scratch/jax-cache")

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

__all__ = ["configure"]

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


def configure(cache_dir: str | os.PathLike | None = None) -> None:
    """Keep compiled XLA kernels on disk between runs (JAX's persistent compilation cache).

    Args:
        cache_dir: where the compiled kernels go. Default: `JAX_COMPILATION_CACHE_DIR`
            if set (the Makefile sets ``.cache/jax``), else ``~/.cache/scs_jax/jax``.

    Also drops XLA's false-alarm log lines about the ``+prefer-no-gather`` /
    ``+prefer-no-scatter`` tuning attributes when a cached kernel is loaded on a CPU
    with AVX-512 (jax-ml/jax#38445; what was checked is in this module's docstring).
    Process-wide and idempotent; call it before the first kernel compiles.
    """
    import jax
    from jax._src import compilation_cache

    path = cache_dir or os.environ.get("JAX_COMPILATION_CACHE_DIR")
    path = Path(path) if path else Path.home() / ".cache" / "scs_jax" / "jax"
    jax.config.update("jax_compilation_cache_dir", str(path))
    load = compilation_cache.get_executable_and_time
    if not getattr(load, "drops_tuning_feature_logs", False):
        compilation_cache.get_executable_and_time = _without_tuning_feature_logs(load)
