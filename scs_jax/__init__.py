"""scs_jax: batch fault diagnosis by Stochastic Constraint Suspension (Rossi 2012), in JAX.

Declare a model from components, nodes and sensors; `build()` it; `diagnose` a batch of
readings: detection and isolation under every suspension at once.
"""

from . import parity as parity
from . import persistence as persistence
from . import stats as stats
from .consistency import AbstractConsistencyTest as AbstractConsistencyTest
from .consistency import ChiSquare as ChiSquare
from .consistency import FixedThreshold as FixedThreshold
from .consistency import Percent as Percent
from .engine import Diagnosis as Diagnosis
from .engine import NodeStats as NodeStats
from .engine import PrecisionWarning as PrecisionWarning
from .engine import detect as detect
from .engine import diagnose as diagnose
from .explain import Explanation as Explanation
from .explain import explain as explain
from .isolability import Isolability as Isolability
from .isolability import isolability as isolability
from .isolability import linear_isolability as linear_isolability
from .isolability import linear_suspects as linear_suspects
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
from .modes import OnePass as OnePass
from .suspensions import candidate_masks as candidate_masks
from .timeseries import Carry as Carry
from .timeseries import SeriesDiagnosis as SeriesDiagnosis
from .timeseries import diagnose_series as diagnose_series

__version__ = "0.1.0"
