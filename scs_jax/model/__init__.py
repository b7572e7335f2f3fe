"""Declaring and building constraint models.

- `_components`: components and their relations (`AbstractComponent`, `Relation`,
  `Gain`, `Adder`, `Linear`, `Function`);
- `_model`: the declaration (`Model`, `Sensor`, `Group`) and `build()`: validation and
  the one-pass schedule; `_compiled`: the built model (`CompiledModel`) and its parts;
  `_lint`: the model's warnings (shared readings, nodes never tested);
- `_families`: relations that compute the same function, grouped into kinds that both
  modes' kernels evaluate as one vmapped call; `_fields`: per-trial array fields and a
  model's floats at one dtype;
- `_edit`: a built model's sensors and groups as declarations again (`sensors_of`,
  `groups_of`), to build a changed model.
"""

from ._compiled import SourceSpec as SourceSpec
from ._components import AbstractComponent as AbstractComponent
from ._components import Adder as Adder
from ._components import Function as Function
from ._components import Gain as Gain
from ._components import Linear as Linear
from ._components import Relation as Relation
from ._edit import groups_of as groups_of
from ._edit import sensors_of as sensors_of
from ._families import Families as Families
from ._families import Kind as Kind
from ._families import cheap_key as cheap_key
from ._families import families as families
from ._families import trial_index as trial_index
from ._fields import cast as cast
from ._fields import with_fields as with_fields
from ._model import CompiledModel as CompiledModel
from ._model import Group as Group
from ._model import Model as Model
from ._model import NodeNameWarning as NodeNameWarning
from ._model import RedundancyWarning as RedundancyWarning
from ._model import Sensor as Sensor
from ._model import SharedReadingWarning as SharedReadingWarning
