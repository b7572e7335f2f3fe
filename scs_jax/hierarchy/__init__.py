"""Hierarchical models: subsystems with constraint models of their own (thesis §2.2.3,
Appendix B `ModelSwitchLevel`, §5.2).

    pump_gain = Gain("pump", "power", "flow", k=6.0)             # the top-level aggregate
    inside = Model(
        [Gain("motor", "in", "speed", 2.0), Gain("impeller", "speed", "out", 3.0)],
        [Sensor("p_in", "in", 0.01), Sensor("speed", "speed", 0.01), Sensor("q_out", "out", 0.01)],
    )
    pump = Subsystem(pump_gain, inside, ports={"in": "power", "out": "flow"},
                     shared={"p_in": "power_sensor", "q_out": "flow_sensor"})
    sensors = [Sensor("power_sensor", "power", 0.01), Sensor("flow_sensor", "flow", 0.01),
               Sensor("out_sensor", "out", 0.01)]
    h = Hierarchy([pump_gain, Gain("pipe", "flow", "out", 0.5)], sensors,
                  subsystems=[pump]).build()
    d = diagnose_hierarchy(h, readings, pfa=0.01)   # readings [B, len(h.sensor_names)]
    d.suspect_names(0)                               # e.g. ["pump/impeller"]

"A top level model may have components representing subsystems so that a fault could
first be isolated to a subsystem. Lower level constraint models within this component
could then be used to further isolate the failure." A `Subsystem` is a component of the
top model (its relations are the subsystem's aggregate constraints) together with a
model of its inside, whose boundary nodes (`ports`) are bound to the component's nodes.

Readings. One array [B, n_sensors] in `CompiledHierarchy.sensor_names` order: the top
model's sensors, then each subsystem's own sensors, named "sub/sensor". A sub-model
sensor listed in `shared` ({sub sensor: parent sensor}) reads the parent sensor's column
(one physical sensor seen by both levels: it must sit at a port bound to the parent
sensor's node and have its σ); every other sub-model sensor has a column of its own.

Diagnosis (`diagnose_hierarchy`), per trial, every step batched (no loop over trials):

1. The top model is diagnosed on its columns ("singles" candidates).
2. Descent. Sub-model s is diagnosed on the trials where it is needed: by default
   (`descend="suspect"`) every trial where s's component is a top-level suspect;
   `descend="isolated"` (the thesis's literal rule: "if a fault is isolated to a single
   component that contains a sublevel constraint model") only where no other top-level
   suspect suspends a component (co-suspect sensors allowed). Trials that need no
   sub-model never reach it, and a sub-model no trial needs is not run. Those rows are
   gathered into one batch, padded (by repetition) to a power of two of at least 256
   rows so that few batch shapes compile, and, in the one-pass mode, isolated in blocks
   of 256 trials (the engine's default block for a small model, 4096, would make a few
   rows costly; a `chunk` argument overrides it). Sub-models that differ only in their components'
   parameters (the eleven thrusters' valve and chamber, but for the force directions)
   are diagnosed in one call: their rows stacked, each row carrying its own sub-model's
   differing fields as per-trial `params` (`CompiledHierarchy.alike`).
3. Combination over *paths*: the top model's candidate names ("thruster_5", "gps") and
   each sub-model's candidates as "sub/name" ("thruster_5/valve"); a shared sensor is
   one path, named by its parent sensor. A path's *image* at a level is the set of that
   level's objects it suspends: "pump/impeller" is {pump} at the top and {impeller} in
   the pump; "flow_sensor" is {flow_sensor} at the top and {q_out} in the pump; "pipe"
   is nothing in the pump; a top path that suspends the pump suspends the whole pump
   model. A path is a suspect iff the top detected and, at every level diagnosed on
   that trial, the level detected nothing, or its image is the whole level, or its
   image is a suspect there (an image no single candidate matches is added to that
   level's candidates); a sub-model's own paths ("pump/...") moreover need it to have
   run and detected on that trial. So a suspect explains every inconsistency seen at
   every level: the top level's redundancy (readings beyond the subsystem's ports)
   removes port-sensor suspects of a sub-model, and a sub-model's inconsistency removes
   top-level suspects outside it.
4. The subsystem's own path. Where the sub-model detected and some path it can confirm
   (an image that is one of its candidates: an inner part, or a shared port sensor)
   survives, the path "s" is replaced by the survivors. Where the sub-model finds
   nothing inconsistent, or none of its candidates survives, "s" keeps its top-level
   verdict: the fault lies in the subsystem as a whole, and its inside cannot say where
   (e.g. a port without a reading, or too few internal sensors).

`detected` is the top model's (a sub-model runs only on top-detected trials, so its
detections add none). `candidates_evaluated` [B] counts the suspension masks evaluated
per trial: the top model's on its detected trials, plus a sub-model's on the trials
where it ran and detected (a detection pass alone counts 0), for comparison with the
flat model's count.

When it equals the flat model. `flatten(h)` is the same system as one model (each
subsystem component replaced by its inside). If every port node of a descended
subsystem holds a sensor the sub-model shares, the aggregate relation is the exact
composition of its inside, and the fault is seen at the top level, the hierarchical
suspects equal the flat model's suspects, noise-free; under noise they can differ on
trials near a threshold, because the tests at a port node are split between the levels
(e.g. two dof-1 tests instead of one dof-2). They differ by construction where the top
level cannot see the fault (an internal sensor fault, or a compensating pair inside:
nothing descends), or where a port node has no sensor (the sub-model lacks the value
the rest of the parent model propagates there, so it isolates less, and "s" stays).

Choices: "singles" candidates at every level (plus the images that need a candidate of
their own); one level of sub-models (a sub-model that is itself a `Hierarchy` is
refused: flatten it first, or lift its subsystems to the top); `pfa` a scalar for every
level's node tests, or {node path: pfa} with sub-level nodes as "sub/node" (the
sub-model's node names, ports included), others 0.01; `params` {component path:
{field: [B, ...]}}, sub-level components as "sub/name"; other keyword arguments (`mode`,
`method`, `chunk`, `compact`, `devices`) go to every level's `scs_jax.diagnose`.
"""

from ._declare import CompiledHierarchy as CompiledHierarchy
from ._declare import Hierarchy as Hierarchy
from ._declare import Subsystem as Subsystem
from ._diagnose import HierarchicalDiagnosis as HierarchicalDiagnosis
from ._diagnose import diagnose_hierarchy as diagnose_hierarchy
from ._flatten import flatten as flatten

__all__ = [
    "CompiledHierarchy",
    "HierarchicalDiagnosis",
    "Hierarchy",
    "Subsystem",
    "diagnose_hierarchy",
    "flatten",
]
