"""Plain per-trial NumPy implementations of both modes: the test oracles and the speed
baselines. They share no code with the kernels (no JAX transformation, one trial and one
suspension at a time), so an agreement between the two is evidence.

- `scs_jax.reference.one_pass`: the one-pass semantics (DESIGN.md, "Semantics"), node by
  node: every value, its origin, each node's test.
- `scs_jax.reference.global_`: the global mode, the whole model's weighted least squares
  by Gauss–Newton and its χ² test, one suspension at a time.
"""

import warnings

from . import global_ as global_
from . import one_pass as one_pass


def __getattr__(name: str):
    # Before it was a package, `scs_jax.reference` was the one-pass oracle: its names
    # still resolve here, for one release.
    if name in one_pass.__all__:
        warnings.warn(
            f"scs_jax.reference.{name} is deprecated: import it from "
            "scs_jax.reference.one_pass (the old path goes in the next release).",
            DeprecationWarning,
            stacklevel=2,
        )
        return getattr(one_pass, name)
    raise AttributeError(f"module 'scs_jax.reference' has no attribute {name!r}")
