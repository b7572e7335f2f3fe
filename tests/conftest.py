"""Test-wide JAX settings: float64 available, strict promotion, rank errors.

Functions follow their inputs' dtype, so float32 is tested by passing float32 arrays.
"""

import jax

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_dtype_promotion", "strict")
jax.config.update("jax_numpy_rank_promotion", "raise")
