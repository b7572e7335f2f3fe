"""Static checks of a built model for the one-pass mode.

`_unsourced_nodes`: port names that look like typos (build warns, NodeNameWarning).
`_undetectable`: why no node can ever hold two values (build warns, RedundancyWarning).
`shared_readings`: nodes whose values reach them carrying the same reading along
several paths. The one-pass node test treats a node's values as independent; values
that share a reading are correlated, so the node rejects more often than its P(FA)
(the global mode counts every reading once and tests such a node exactly).
"""

from __future__ import annotations

import difflib
from typing import NamedTuple

__all__ = ["SharedReading", "shared_readings"]


class SharedReading(NamedTuple):
    node: str
    sensor: str
    paths: int  # values at the node that carry this sensor's reading
    certain: bool  # False: some path depends on which message is selected at run time

    def message(self) -> str:
        may = "" if self.certain else " (depending on the values selected)"
        return (
            f"node {self.node!r} receives {self.sensor!r} by {self.paths} paths{may}: its "
            "false-alarm rate will exceed the requested P(FA); mode='global' tests it exactly"
        )


def shared_readings(model) -> list[SharedReading]:
    """Every (node, sensor) pair whose reading reaches the node in several of its values,
    under one-pass propagation with all readings present (static; empty for a model the
    one-pass mode refuses)."""
    if model.loop is not None:
        return []
    n_sensors = len(model.sensor_names)
    sigma = [float(s) for s in model.sensor_sigma]
    prov: dict[int, tuple[frozenset, bool]] = {}  # relation id -> (sensors, certain)
    for spec in model.relations:  # schedule order: sources come first
        sensors, certain = set(), True
        for src in spec.sources:
            if src.sensors:  # sensor preference: the lowest σ, the first of equals
                sensors.add(min(src.sensors, key=lambda i: (sigma[i], i)))
            else:
                known = [prov[j] for j in src.relations if j in prov]
                for s, c in known:
                    sensors |= s
                    certain &= c
                certain &= len(known) <= 1
        prov[spec.id] = (frozenset(sensors), certain)
    out = []
    for v, slots in enumerate(model.slots):
        count: dict[int, int] = {}
        sure: dict[int, bool] = {}
        for value in slots:
            if value < n_sensors:
                s, c = frozenset({value}), True
            else:
                s, c = prov[value - n_sensors]
            for i in s:
                count[i] = count.get(i, 0) + 1
                sure[i] = sure.get(i, True) and c
        for i, k in sorted(count.items()):
            if k >= 2:
                out.append(SharedReading(model.node_names[v], model.sensor_names[i], k, sure[i]))
    return out


_NO_SENSORS = (
    "the model has no sensors: nothing can ever be detected (no relation ever has a value "
    "to propagate, in either mode). Add sensors."
)

_TYPO_LOOKUPS = 8


def _unsourced_nodes(comps, node_names, sensors_at) -> list[str]:
    """Port names that look like typos: an input port of one component that no other
    component touches and no sensor measures (so the relations reading it never run),
    named like another node of the model."""
    users: dict[str, list[int]] = {}
    for ci, c in enumerate(comps):
        for p in c.inputs + c.outputs:
            users.setdefault(p, []).append(ci)
    suspects = [
        (node, users[node][0])
        for v, node in enumerate(node_names)
        if not sensors_at[v] and len(users[node]) == 1 and node in comps[users[node][0]].inputs
    ]
    out = []
    # A look-up is O(n_nodes) (0.25 s among 10,000 like names): the first few only.
    for node, ci in suspects[:_TYPO_LOOKUPS]:
        like = difflib.get_close_matches(node, [n for n in node_names if n != node], 1, 0.7)
        if not like:
            continue
        comp = comps[ci].name
        out.append(
            f"node {node!r} is read by component {comp!r}, but no sensor measures it and no "
            f"other component writes it, so {comp!r}'s relations that read it never run: "
            f"a typo for {like[0]!r}? Fix the port name; or, if {node!r} is meant, declare "
            "the model's nodes (Model(..., nodes=[...]), which also turns typos into "
            "errors), or silence this with warnings.filterwarnings('ignore', "
            "category=scs_jax.model._model.NodeNameWarning)."
        )
    return out


def _undetectable(specs, node_names, sensors_at, into, loop) -> str | None:
    """Why no node can ever hold two values under one-pass propagation with every
    reading present (None if some node can): a relation has a value when each node it
    reads has a sensor or a relation of another component with a value."""
    if not any(sensors_at):
        return _NO_SENSORS
    if loop:
        return None  # the one-pass mode refuses the model; the global mode checks its own
    live: dict[int, bool] = {}
    for spec in specs:  # schedule order: a relation's sources come first
        live[spec.id] = all(
            src.sensors or any(live.get(j, False) for j in src.relations) for src in spec.sources
        )
    counts = [len(sensors_at[v]) + sum(live[k] for k in into[v]) for v in range(len(node_names))]
    if any(c >= 2 for c in counts):
        return None
    example = ""
    by_id = {spec.id: spec for spec in specs}
    for v in range(len(node_names)):
        got = [by_id[k].label for k in into[v] if live[k]]
        if got and not sensors_at[v]:
            example = f"; e.g. node {node_names[v]!r} gets only {got[0]!r}"
            break
    return (
        "no node can hold two values under one-pass propagation (each gets at most one "
        f"sensor reading or relation message{example}), so nothing can ever be detected "
        "in mode='one_pass': add a sensor at a node that a relation already reaches "
        "(model.summary() lists each node's values)."
    )
