"""The global mode: the whole model as one weighted least-squares system, one test.

- `_mode`: `GlobalParity` (detection and isolation in blocks of trials, the linear
  path's one factorization per call, the general per-trial path);
- `_rows`: the constraint and reading rows, their Jacobian and the initial guess, by
  relation families (`System`: the rows' static structure);
- `_solve`: the shared factorization (a constant Jacobian factored once on the host,
  trials grouped by variances and missing rows, the deletion formula for every
  candidate); `_general`: each trial its own Gauss–Newton fit and factorization.

`system` and `System` describe a model's rows; `assembly`, `param_fields`, `trial`, `rows`
and `jacobian` evaluate them for one trial (`scs_jax.analysis` reads the model's linear
limit from them).
"""

from ._mode import GlobalParity as GlobalParity
from ._mode import System as System
from ._mode import system as system
from ._rows import _jacobian as jacobian
from ._rows import _rows as rows
from ._rows import assembly as assembly
from ._rows import param_fields as param_fields
from ._rows import trial as trial

__all__ = [
    "GlobalParity",
    "System",
    "assembly",
    "jacobian",
    "param_fields",
    "rows",
    "system",
    "trial",
]
