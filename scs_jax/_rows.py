"""The suspects of one trial by name: the accessor every batched result shares."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from jax import Array


def suspect_names(suspects: Array, names: Sequence[str], trial: int) -> list[str]:
    """Names of the suspects of one trial: `names[k]` where `suspects[trial, k]`.

    suspects: [B, n] bool; names: [n]; trial: an int in [-B, B) (IndexError outside the
    batch, naming its size).
    """
    n = suspects.shape[0]
    if not isinstance(trial, int | np.integer) or not -n <= trial < n:
        raise IndexError(f"trial {trial!r} is outside this batch of {n} trials.")
    row = np.asarray(suspects[int(trial)])
    return [name for name, s in zip(names, row, strict=True) if s]
