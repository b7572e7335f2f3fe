"""Declaring and building constraint models."""

from ._components import AbstractComponent as AbstractComponent
from ._components import Adder as Adder
from ._components import Function as Function
from ._components import Gain as Gain
from ._components import Linear as Linear
from ._components import Relation as Relation
from ._model import CompiledModel as CompiledModel
from ._model import Group as Group
from ._model import Model as Model
from ._model import NodeNameWarning as NodeNameWarning
from ._model import RedundancyWarning as RedundancyWarning
from ._model import Sensor as Sensor
from ._model import SharedReadingWarning as SharedReadingWarning
