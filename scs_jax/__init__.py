"""scs_jax: batch fault diagnosis by Stochastic Constraint Suspension (Rossi 2012), in JAX.

Declare a model from components, nodes and sensors; `build()` it; `diagnose` a batch of
readings: detection and isolation under every suspension at once.
"""

from . import _moved
from . import parity as parity
from . import persistence as persistence
from . import stats as stats
from .analysis import Explanation as Explanation
from .analysis import Isolability as Isolability
from .analysis import explain as explain
from .analysis import isolability as isolability
from .analysis import linear_isolability as linear_isolability
from .analysis import linear_suspects as linear_suspects
from .consistency import AbstractConsistencyTest as AbstractConsistencyTest
from .consistency import ChiSquare as ChiSquare
from .consistency import FixedThreshold as FixedThreshold
from .consistency import Percent as Percent
from .diagnosis import Diagnosis as Diagnosis
from .diagnosis import PrecisionWarning as PrecisionWarning
from .diagnosis import detect as detect
from .diagnosis import diagnose as diagnose
from .model import AbstractComponent as AbstractComponent
from .model import Adder as Adder
from .model import CompiledModel as CompiledModel
from .model import Function as Function
from .model import Gain as Gain
from .model import Group as Group
from .model import Linear as Linear
from .model import Model as Model
from .model import NodeNameWarning as NodeNameWarning
from .model import RedundancyWarning as RedundancyWarning
from .model import Relation as Relation
from .model import Sensor as Sensor
from .model import SharedReadingWarning as SharedReadingWarning
from .modes import AbstractMode as AbstractMode
from .modes import GlobalParity as GlobalParity
from .modes import NodeStats as NodeStats
from .modes import OnePass as OnePass
from .suspensions import candidate_masks as candidate_masks
from .timeseries import Carry as Carry
from .timeseries import SeriesDiagnosis as SeriesDiagnosis
from .timeseries import diagnose_series as diagnose_series

__version__ = "0.1.0"

_moved.install()


def __getattr__(name: str):
    # `scs_jax.engine` and the other module paths that moved (`scs_jax._moved`).
    return _moved.attribute(name)
