"""The driver: `diagnose` and `detect` around a consistency mode.

The driver validates the inputs (`_inputs`, before any tracing), builds the threshold
table, runs the mode's detection on the batch, isolates the detected trials with the
mode's isolation (compaction; trials across devices: `_sharding`), and assembles the
named result (`Diagnosis`). How one suspension is checked is the mode's business
(`scs_jax.modes`). `diagnose`, `detect`, `Diagnosis` and `PrecisionWarning` are also at the
top level (`scs.diagnose`, ...); `trial_sharding` and `shard_trials` place trials across
devices (multi-host notes in their docstrings). `isolate_rows`, `check_inputs`,
`threshold_table_of`, `pfa_vector` and `DEFAULT_PFA` are the driver's steps that the
layers above it (time series, the references) share.
"""

from ._driver import Diagnosis as Diagnosis
from ._driver import detect as detect
from ._driver import diagnose as diagnose
from ._driver import isolate_rows as isolate_rows
from ._driver import resolve_mode as resolve_mode
from ._inputs import DEFAULT_PFA as DEFAULT_PFA
from ._inputs import PrecisionWarning as PrecisionWarning
from ._inputs import _check_inputs as check_inputs
from ._inputs import _pfa_vector as pfa_vector
from ._inputs import _table as threshold_table_of
from ._sharding import shard_trials as shard_trials
from ._sharding import trial_sharding as trial_sharding

__all__ = [
    "DEFAULT_PFA",
    "Diagnosis",
    "PrecisionWarning",
    "check_inputs",
    "detect",
    "diagnose",
    "isolate_rows",
    "pfa_vector",
    "resolve_mode",
    "shard_trials",
    "threshold_table_of",
    "trial_sharding",
]
