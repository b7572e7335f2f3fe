"""Test-wide JAX settings: float64 available, strict promotion, rank errors.

Functions follow their inputs' dtype, so float32 is tested by passing float32 arrays.
"""

import gc
import os
from pathlib import Path

import jax
import pytest

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_dtype_promotion", "strict")
jax.config.update("jax_numpy_rank_promotion", "raise")

# Compiled kernels are reused across test processes (and notebook kernels, via the env).
os.environ.setdefault(
    "JAX_COMPILATION_CACHE_DIR", str(Path(__file__).parents[1] / ".cache" / "jax")
)
jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])


# Files of a minute or more of compiles on 2 cores (`pytest --durations`), longest first.
_FIRST = {
    name: k
    for k, name in enumerate(
        (
            "test_notebooks.py",
            "test_global.py",
            "test_reference_equivalence.py",
            "test_tuning.py",
            "test_study_isolation.py",
            "test_study_detection.py",
            "test_engine.py",
            "test_planned.py",
        )
    )
}


def pytest_collection_modifyitems(config, items):
    """Tests marked `slow` (each a minute or more on 2 cores, covered in smaller form by
    others) run only with SCS_SLOW=1, so `make test` stays near ten minutes."""
    # The longest files first, so that under pytest-xdist (`make test`) no worker starts
    # one of them last while the other sits idle.
    items.sort(key=lambda item: _FIRST.get(item.fspath.basename, len(_FIRST)))
    if os.environ.get("SCS_SLOW") == "1":
        return
    skip = pytest.mark.skip(reason="slow: set SCS_SLOW=1 to run")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(autouse=True, scope="module")
def _free_compiled_kernels():
    """Drop every compiled executable after each test module.

    Each XLA:CPU executable holds memory mappings; a full run keeps thousands, and past
    the kernel's vm.max_map_count (65,530) a compile's mmap fails and XLA segfaults."""
    yield
    jax.clear_caches()
    gc.collect()
