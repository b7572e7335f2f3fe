"""What a model can tell apart, and why a trial alarmed.

- `isolability` (`_isolability`): noise-free isolability in either mode, the suspects
  of a generic fault in every object; `linear_isolability` / `linear_suspects`, the
  model's linear-algebraic limit, which the global mode reaches.
- `explain` (`_explain`): one trial's values at every node, with their origins, and each
  node's test.

Every name here is also at the top level (`scs.isolability`, `scs.explain`, ...).
"""

from ._explain import Explanation as Explanation
from ._explain import NodeView as NodeView
from ._explain import explain as explain
from ._isolability import Isolability as Isolability
from ._isolability import isolability as isolability
from ._isolability import linear_isolability as linear_isolability
from ._isolability import linear_suspects as linear_suspects

__all__ = [
    "Explanation",
    "Isolability",
    "NodeView",
    "explain",
    "isolability",
    "linear_isolability",
    "linear_suspects",
]
