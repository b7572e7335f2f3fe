"""Test-wide JAX settings: float64 available, strict promotion, rank errors.

Functions follow their inputs' dtype, so float32 is tested by passing float32 arrays.
"""

import os
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_dtype_promotion", "strict")
jax.config.update("jax_numpy_rank_promotion", "raise")

# Compiled kernels are reused across test processes (and notebook kernels, via the env).
os.environ.setdefault(
    "JAX_COMPILATION_CACHE_DIR", str(Path(__file__).parents[1] / ".cache" / "jax")
)
jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])


def pytest_collection_modifyitems(config, items):
    """Tests marked `slow` (each a minute or more on 2 cores, covered in smaller form by
    others) run only with SCS_SLOW=1, so `make test` stays near ten minutes."""
    import pytest

    # The scan kernels of tests/test_timeseries.py first: late in a full run their XLA
    # compile aborted twice (alone, and early, they pass; not understood yet).
    items.sort(key=lambda item: 0 if item.fspath.basename == "test_timeseries.py" else 1)
    if os.environ.get("SCS_SLOW") == "1":
        return
    skip = pytest.mark.skip(reason="slow: set SCS_SLOW=1 to run")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)
