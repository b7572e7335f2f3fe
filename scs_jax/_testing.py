"""What the test suite reaches inside the package, in one place.

Tests use the public API, or the private modules and helpers named here: a move inside
a package then changes this file, not the tests, and no test imports a private module
of its own accord (`tests/test_architecture.py` checks both). Nothing here is API.
"""

from ._validation import validate_params
from .apps.spacecraft import maneuver, simulator
from .diagnosis import _inputs as inputs
from .low_level import _redundant as low_level
from .model import _components as components
from .modes.global_ import _reduced as global_reduced
from .modes.global_ import _rows as global_rows
from .modes.global_ import _shared as global_shared
from .modes.one_pass import _family_calls as family_calls
from .modes.one_pass import _kernel_call as kernel_call
from .modes.one_pass import _lanes as lanes
from .modes.one_pass import _mode as one_pass
from .modes.one_pass import _planned as planned
from .modes.one_pass import _program as program
from .reference import global_ as reference_global
from .reference import one_pass as reference
from .studies import _common as studies_common
from .studies import accel, fig20, noise_free
from .tuning import _data as tuning_data
from .tuning import _gradient as tuning_gradient
from .tuning import _thresholds as tuning_thresholds

__all__ = [
    "accel",
    "components",
    "family_calls",
    "fig20",
    "global_reduced",
    "global_rows",
    "global_shared",
    "inputs",
    "kernel_call",
    "lanes",
    "low_level",
    "maneuver",
    "noise_free",
    "one_pass",
    "planned",
    "program",
    "reference",
    "reference_global",
    "simulator",
    "studies_common",
    "tuning_data",
    "tuning_gradient",
    "tuning_thresholds",
    "validate_params",
]
