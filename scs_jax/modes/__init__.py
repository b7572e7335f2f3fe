"""Consistency modes: how a suspension is checked (`diagnose(..., mode=...)`).

`AbstractMode` (`_base`) is the interface the driver calls; each mode is a package:
`one_pass` (the thesis's node propagation, the default) and `global_` (the whole model's
parity test). What both share: `_base` (the interface, `NodeStats`, `Detection`, the
threshold table) and `_blocks` (fixed blocks of trials). Relation families, which both
modes' kernels evaluate, belong to the model (`scs_jax.model`).
"""

from ._base import AbstractMode as AbstractMode
from ._base import Detection as Detection
from ._base import NodeStats as NodeStats
from ._base import threshold_table as threshold_table
from .global_ import GlobalParity as GlobalParity
from .one_pass import OnePass as OnePass
