"""Batches in fixed blocks, shared by the modes: padded batch sizes and fixed blocks of
row indices, so a kernel compiles once per model and candidate set."""

from __future__ import annotations

import numpy as np

__all__ = ["blocks", "padded_size"]


def padded_size(n: int) -> int:
    """Batch sizes are rounded up (powers of two to 4096, then multiples of 4096) so
    that calls with nearby batch sizes share one compiled kernel."""
    return max(1, 1 << (n - 1).bit_length()) if n <= 4096 else -(-n // 4096) * 4096


def blocks(rows: np.ndarray, size: int):
    """Fixed blocks of `size` row indices (the last one padded by repetition), so a
    kernel compiles once per model and candidate set, whatever the detections."""
    for start in range(0, rows.size, size):
        block = rows[start : start + size]
        yield block, np.concatenate([block, np.full(size - block.size, block[-1])])
