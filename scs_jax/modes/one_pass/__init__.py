"""The one-pass mode: the thesis's node-by-node propagation, and its kernels.

- `_mode`: `OnePass` (the semantics of DESIGN.md, vmapped over suspension masks, and the
  driver of the faster methods); `_messages`: the two messages of the semantics (node →
  relation, relation → node), shared by every kernel.
- `_program`, `_kernels`: the model as data (per-level index tables of relation
  families) and the family kernels that run it, one vmapped call per kind and level;
  `_family_calls`, `_kernel_call`: their tables cached per model, packed arguments and
  jitted calls, block sizes.
- `_planned`: planned isolation, recomputing only what a suspension changes, pairs from
  singles; `_lanes`: kernels with trials on the last axis (fast detection, the unrolled
  plan's building blocks).

Outside this package the mode is `OnePass`; `propagate`, `check`, `Values` and
`with_params` are its semantics for one trial (the tests' and `explain`'s view), and
`relation_output` the message one relation sends its target (mean, and variance by
`jax.jacfwd`); `detect_kernel`, `KernelArgs`, `detection_tables` and `block_size` are the
family detection kernel that the time axis scans over steps (`scs_jax.timeseries`).
"""

from ._family_calls import block_size as block_size
from ._family_calls import detection_tables as detection_tables
from ._kernels import Args as KernelArgs
from ._kernels import detect as detect_kernel
from ._messages import relation_output as relation_output
from ._mode import OnePass as OnePass
from ._mode import Values as Values
from ._mode import check as check
from ._mode import propagate as propagate
from ._mode import with_params as with_params

__all__ = [
    "KernelArgs",
    "OnePass",
    "Values",
    "block_size",
    "check",
    "detect_kernel",
    "detection_tables",
    "propagate",
    "relation_output",
    "with_params",
]
