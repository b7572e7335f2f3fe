"""Why a node rejected: every value at every node of one trial, with its origin.

`diagnose` reports per node only the test's outcome (statistic, dof, threshold,
estimate). `explain(model, reading)` shows what went into each test, for one trial
and one suspension, in the one-pass mode's semantics (thesis Fig. 8, steps 0–2):

    >>> print(scs.explain(model, readings[0], pfa=0.01))
    node flow: REJECT  D = 98.1 > T = 6.63 (dof 1), x̂ = 2.49 ± 0.045
        2.9800 ± 0.1000  sensor flow_meter
        2.3600 ± 0.0500  pump: power -> flow
    ...

It runs the plain per-trial NumPy reference (`scs_jax.reference`), so it is exact but
slow: for looking at a handful of trials, not for batches.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np

from ..consistency import AbstractConsistencyTest, ChiSquare
from ..diagnosis import DEFAULT_PFA, pfa_vector
from ..model import CompiledModel
from ..reference import one_pass as reference
from ..suspensions import candidate_masks

__all__ = ["Explanation", "NodeView", "explain"]


class NodeView(NamedTuple):
    """One node: its values (`reference.Value`: value, variance, origin) and its test."""

    name: str
    values: tuple[reference.Value, ...]
    reject: bool
    statistic: float
    dof: int
    threshold: float
    estimate: float
    variance: float

    def __str__(self) -> str:
        if self.dof < 1:
            head = f"node {self.name}: untested ({len(self.values)} value(s))"
        else:
            verdict, cmp = ("REJECT", ">") if self.reject else ("ok", "≤")
            head = (
                f"node {self.name}: {verdict}  D = {self.statistic:.4g} {cmp} "
                f"T = {self.threshold:.4g} (dof {self.dof}), "
                f"x̂ = {self.estimate:.6g} ± {np.sqrt(self.variance):.3g}"
            )
        rows = [f"    {v.value:.6g} ± {np.sqrt(v.variance):.4g}  {v.origin}" for v in self.values]
        return "\n".join([head, *rows])


class Explanation(NamedTuple):
    """Every node of one trial under one suspension (`suspended`: object names)."""

    nodes: tuple[NodeView, ...]
    suspended: tuple[str, ...]

    @property
    def rejected(self) -> list[str]:
        """Names of the nodes that reject."""
        return [n.name for n in self.nodes if n.reject]

    def node(self, name: str) -> NodeView:
        """One node by name."""
        for n in self.nodes:
            if n.name == name:
                return n
        raise KeyError(f"No node {name!r}; nodes: {[n.name for n in self.nodes]}.")

    def __str__(self) -> str:
        head = f"suspended: {', '.join(self.suspended) or 'nothing'}"
        return "\n".join([head, *(str(n) for n in self.nodes)])


def explain(
    model: CompiledModel,
    reading,
    *,
    pfa: float | Sequence[float] | Mapping[str, float] | None = None,
    test: AbstractConsistencyTest | None = None,
    suspend: str | Sequence[str] = (),
    params: Mapping[str, Mapping[str, Any]] | None = None,
) -> Explanation:
    """The values and test of every node for one trial.

    Args:
        model: a built model.
        reading: [n_sensors], in `model.sensor_names` order; NaN = missing.
        pfa, test: as `diagnose` (default P(FA) 0.01 at every node).
        suspend: an object or group name, or several names suspended together.
        params: this trial's component fields, {component: {field: value}}.
    """
    if not isinstance(model, CompiledModel):
        raise ValueError(f"model must be a built model (Model(...).build()); got {type(model)}.")
    z = np.asarray(reading, dtype=float)
    if z.shape != (model.n_sensors,):
        raise ValueError(
            f"explain takes one trial's readings, shape ({model.n_sensors},) in "
            f"model.sensor_names order; got shape {z.shape}. For a batch, pick one row."
        )
    if pfa is not None and test is not None:
        raise ValueError("Give either pfa (for the chi-square test) or test, not both.")
    if test is None:
        test = ChiSquare(pfa_vector(model, DEFAULT_PFA if pfa is None else pfa))
    names = (suspend,) if isinstance(suspend, str) else tuple(suspend)
    mask = np.zeros(model.n_objects, bool)
    if names:
        mask = np.asarray(candidate_masks(model, [names])[1][0], bool)
    values = reference.propagate(model, z, mask, params)
    stats = reference.check(values, test)
    nodes = tuple(
        NodeView(name, tuple(v), bool(r), float(d), int(k), float(t), float(x), float(var))
        for name, v, (r, d, k, t, x, var) in zip(model.node_names, values, stats, strict=True)
    )
    return Explanation(nodes, names)
