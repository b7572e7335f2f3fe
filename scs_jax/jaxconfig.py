"""Process-wide JAX settings for the command line and benchmarks (never on import)."""

from __future__ import annotations

import os
from pathlib import Path


def configure(cache_dir: str | os.PathLike | None = None) -> None:
    """Keep compiled XLA kernels on disk between runs (`JAX_COMPILATION_CACHE_DIR`,
    default ~/.cache/scs_jax/jax): the spacecraft kernels take tens of seconds to compile."""
    import jax

    path = cache_dir or os.environ.get("JAX_COMPILATION_CACHE_DIR")
    path = Path(path) if path else Path.home() / ".cache" / "scs_jax" / "jax"
    jax.config.update("jax_compilation_cache_dir", str(path))
