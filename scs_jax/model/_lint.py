"""Static checks of a built model for the one-pass mode.

`shared_readings`: nodes whose values reach them carrying the same reading along
several paths. The one-pass node test treats a node's values as independent; values
that share a reading are correlated, so the node rejects more often than its P(FA)
(the global mode counts every reading once and tests such a node exactly).
"""

from __future__ import annotations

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
