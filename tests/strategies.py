"""Random small constraint models with simulated readings, for the reference-equivalence tests.

`random_case(topology, variant)` declares a random loop-free model: a tree in the
component–node graph, grown one component at a time, each joining one existing node to
new ones; in every third topology a last component joins two existing nodes (a
non-tree; if its reverse relations close a propagation loop, build() rejects it and it
is kept forward-only). It simulates the true node values from random free inputs per
trial, adds sensor noise, and injects random faults (sensor biases, stuck sensors,
component faults, sometimes two at once) and missing readings (NaN). A component fault
is simulated by perturbing the world the readings come from: a node the component
computes is offset, and everything downstream follows.

Two random streams: `topology` fixes the structure (components, ports, relations,
sensors per node, groups, which fields vary per trial, user functions), `variant` every
number (gains, matrices, process noise, σ, exact sensors, inputs, faults, NaNs, P(FA)s,
thresholds). Numbers are arrays (traced, not static), so variants of one topology share
the engine's compiled code. They are generic, so equal-variance ties between messages
and statistics on their thresholds have measure zero.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax.numpy as jnp
import numpy as np

from scs_jax.model import Adder, Function, Gain, Group, Linear, Model, Relation, Sensor

__all__ = ["RandomCase", "random_case"]


@dataclasses.dataclass
class RandomCase:
    declared: Model
    readings: np.ndarray  # [batch, n_sensors]
    params: dict  # {component: {field: [batch, ...]}}
    pfa: np.ndarray  # [n_nodes], random per node
    ft: np.ndarray  # [n_nodes], FixedThreshold thresholds (node units)
    percent: np.ndarray  # [n_nodes], Percent thresholds (percent)
    faults: list[str]  # per trial, what was injected
    loop: str | None  # build()'s error for the join that closed a propagation loop, if any


class _World:
    """The growing model and the simulation of its true node values."""

    def __init__(self, top: np.random.Generator, par: np.random.Generator, batch: int):
        self.top, self.par, self.batch = top, par, batch
        self.components, self.steps, self.params = [], [], {}
        self.nodes: list[str] = []

    def free(self) -> np.ndarray:
        """A free input per trial, |x| in [0.5, 3], random sign."""
        return self.par.choice([-1.0, 1.0], self.batch) * self.par.uniform(0.5, 3.0, self.batch)

    def new_node(self) -> str:
        self.nodes.append(f"n{len(self.nodes)}")
        return self.nodes[-1]

    def q(self) -> float:
        return 0.0 if self.par.random() < 0.5 else float(self.par.uniform(1e-6, 1e-4))

    def add(self, component, step: Callable[[dict, np.ndarray], None]) -> None:
        """Declare a component with its simulation step `step(values, offset)`, which
        computes its new nodes, one of them offset by `offset` [batch] (a fault)."""
        self.components.append(component)
        self.steps.append(step)

    def simulate(self, offsets: dict[int, np.ndarray]) -> dict[str, np.ndarray]:
        values: dict[str, np.ndarray] = {}
        for i, step in enumerate(self.steps):
            step(values, offsets.get(i, np.zeros(self.batch)))
        return values


def _gain(w: _World, name: str, node: str) -> None:
    k = float(w.par.choice([-1.0, 1.0]) * w.par.uniform(0.3, 3.0))
    k_trial = np.full(w.batch, k)
    if w.top.random() < 0.3:  # a per-trial gain, through `params`
        k_trial = k * w.par.uniform(0.8, 1.2, w.batch)
        w.params[name] = {"k": k_trial}
    other = w.new_node()
    if w.top.random() < 0.5:  # node is the input: y = k x

        def step(v, off, x=node, y=other):
            v[y] = k_trial * v[x] + off

        w.add(Gain(name, node, other, k=np.asarray(k), q=np.asarray(w.q())), step)
    else:  # node is the output: x = y / k

        def step(v, off, x=other, y=node):
            v[x] = v[y] / k_trial + off

        w.add(Gain(name, other, node, k=np.asarray(k), q=np.asarray(w.q())), step)


def _adder(w: _World, name: str, node: str) -> None:
    n = int(w.top.integers(2, 4))
    new = [w.new_node() for _ in range(n)]
    draws = [w.free() for _ in range(n)]
    if w.top.random() < 0.5:  # node is input 0
        ins, out = [node, *new[1:]], new[0]

        def step(v, off):
            for x, d in zip(ins[1:], draws[1:], strict=True):
                v[x] = d
            v[out] = sum(v[x] for x in ins) + off
    else:  # node is the output; the last input closes the sum
        ins, out = new, node

        def step(v, off):
            for x, d in zip(ins[:-1], draws[:-1], strict=True):
                v[x] = d
            v[ins[-1]] = v[out] - sum(v[x] for x in ins[:-1]) + off

    w.add(Adder(name, ins, out, q=w.q()), step)


def _linear(w: _World, name: str, node: str) -> None:
    top, par = w.top, w.par
    n_out = int(top.integers(1, 3))
    A = par.choice([-1.0, 1.0], (n_out, 2)) * par.uniform(0.3, 2.0, (n_out, 2))
    if top.random() < 0.3:
        A[top.integers(n_out), top.integers(2)] = 0.0  # sparse: fewer reverse relations
    b = par.uniform(-1.0, 1.0, n_out)
    b_trial = np.broadcast_to(b, (w.batch, n_out)).copy()
    if top.random() < 0.3:
        b_trial = b + par.normal(0.0, 0.1, (w.batch, n_out))
        w.params[name] = {"b": b_trial}
    q = np.array([w.q() for _ in range(n_out)])
    reverse = bool(top.random() < 0.8)
    free = w.free()
    if n_out == 1 and top.random() < 0.4:  # node is the output; solve an input with A != 0
        j = int(top.choice(np.flatnonzero(A[0])))
        ins = [w.new_node(), w.new_node()]

        def step(v, off, o=1 - j):
            v[ins[o]] = free
            v[ins[j]] = (v[node] - b_trial[:, 0] - A[0, o] * free) / A[0, j] + off

        w.add(Linear(name, ins, (node,), A, b, q, reverse=reverse), step)
        return
    ins = [node, w.new_node()]
    outs = [w.new_node() for _ in range(n_out)]
    hit = int(top.integers(n_out))

    def step(v, off):
        v[ins[1]] = free
        for i, y in enumerate(outs):
            v[y] = A[i, 0] * v[ins[0]] + A[i, 1] * v[ins[1]] + b_trial[:, i] + off * (i == hit)

    w.add(Linear(name, ins, outs, A, b, q, reverse=reverse), step)


def _product(a, b):
    return a * (1 + b**2)


def _product_reverse(z, b):
    return z / (1 + b**2)


def _sincos(x):
    return jnp.sin(x), jnp.cos(x)


@dataclasses.dataclass(frozen=True)
class _Noise:
    """A process-noise function c · (offset + Σ x²), hashable by value: Function's fields
    are static, so equal functions let variants of one topology share a compile."""

    c: float
    offset: float = 0.0

    def __call__(self, *x):
        return self.c * (self.offset + sum(v**2 for v in x))


def _function(w: _World, name: str, node: str) -> None:
    kind = ["sin", "asinh", "product", "sincos"][int(w.top.integers(4))]
    qc = float(w.top.uniform(1e-6, 1e-4))  # a static field of Function: part of the topology
    y = w.new_node()
    if kind == "sin":  # forward only
        comp = Function(name, node, y, jnp.sin, q=qc)

        def step(v, off):
            v[y] = np.sin(v[node]) + off
    elif kind == "asinh":  # y = asinh(x), reverse x = sinh(y)
        comp = Function(name, node, y, jnp.arcsinh, reverse=[Relation((y,), node, jnp.sinh, qc)])

        def step(v, off):
            v[y] = np.arcsinh(v[node]) + off
    elif kind == "product":  # z = x (1 + u²), reverse x = z / (1 + u²); q a function
        u = w.new_node()
        free = w.free()
        comp = Function(
            name,
            (node, u),
            y,
            _product,
            q=_Noise(qc),
            reverse=[Relation((y, u), node, _product_reverse, qc)],
        )

        def step(v, off):
            v[u] = free
            v[y] = v[node] * (1 + v[u] ** 2) + off
    else:  # sincos: two outputs, forward only; one constant and one callable q
        c = w.new_node()
        comp = Function(name, node, (y, c), _sincos, q=(qc, _Noise(qc, 1.0)))

        def step(v, off):
            v[y] = np.sin(v[node]) + off
            v[c] = np.cos(v[node])

    w.add(comp, step)


def _join(w: _World, name: str) -> str | None:
    """A last component reading two existing nodes: the graph is no longer a tree. With
    its reverse relations it usually closes a propagation loop (the one-pass mode would
    refuse it: build()'s loop message is returned, and the join is kept forward-only);
    forward-only, it never does."""
    x = [str(n) for n in w.top.choice(w.nodes, 2, replace=False)]
    A = w.par.choice([-1.0, 1.0], (1, 2)) * w.par.uniform(0.3, 2.0, (1, 2))
    b, q, y = w.par.uniform(-1.0, 1.0, 1), np.array([w.q()]), w.new_node()

    def step(v, off):
        v[y] = A[0, 0] * v[x[0]] + A[0, 1] * v[x[1]] + b[0] + off

    reverse, loop = bool(w.top.random() < 0.7), None
    if reverse:
        built = Model([*w.components, Linear(name, x, (y,), A, b, q)]).build()
        if built.loop is not None:
            reverse, loop = False, built.loop
    w.add(Linear(name, x, (y,), A, b, q, reverse=reverse), step)
    return loop


_KINDS = {"gain": _gain, "adder": _adder, "linear": _linear, "function": _function}


def random_case(
    topology: int, variant: int = 0, batch: int = 32, max_components: int = 5
) -> RandomCase:
    """A random model (structure from `topology`, numbers from `variant`) and `batch`
    trials of readings with random faults and NaNs."""
    top = np.random.default_rng([topology, 0])
    par = np.random.default_rng([topology, 1, variant])
    w = _World(top, par, batch)
    start, x0 = w.new_node(), w.free()
    w.steps.append(lambda v, off: v.__setitem__(start, x0))  # step 0; component i: i + 1
    n_comp = int(top.integers(2, max_components + 1))
    for i in range(n_comp):
        kind = list(_KINDS)[int(top.integers(len(_KINDS)))]
        _KINDS[kind](w, f"c{i}_{kind}", w.nodes[int(top.integers(len(w.nodes)))])
    loop = _join(w, f"c{n_comp}_join") if topology % 3 == 2 else None  # a third: non-trees
    comps = w.components
    nominal = w.simulate({})
    scale = {n: float(np.sqrt(np.mean(nominal[n] ** 2))) + 0.1 for n in w.nodes}

    sensors = []
    for n in w.nodes:
        for j in range(int(top.choice([0, 1, 1, 2, 2, 3]))):
            sigma = 0.0 if par.random() < 0.08 else scale[n] * par.uniform(0.005, 0.05)
            sensors.append(Sensor(f"s{j}_{n}", n, float(sigma)))
    if not sensors:
        sensors.append(Sensor(f"s0_{start}", start, 0.01 * scale[start]))
    objects = [c.name for c in comps] + [s.name for s in sensors]
    groups = [
        Group(f"grp{g}", tuple(top.choice(objects, int(top.integers(2, 4)), replace=False)))
        for g in range(int(top.integers(0, 3)) if len(objects) >= 3 else 0)
    ]

    offsets = {i + 1: np.zeros(batch) for i in range(len(comps))}
    sensor_faults: list[list[tuple[str, int]]] = [[] for _ in range(batch)]
    faults = []
    for t in range(batch):
        what = []
        for _ in range(1 + int(par.random() < 0.15)):
            kind = par.choice(["none", "bias", "stuck", "component"], p=[0.3, 0.25, 0.15, 0.3])
            if kind == "component":
                i = int(par.integers(len(comps)))
                offsets[i + 1][t] += par.choice([-1, 1]) * par.uniform(0.01, 0.5)
                what.append(f"component {comps[i].name}")
            elif kind != "none":
                sensor_faults[t].append((str(kind), int(par.integers(len(sensors)))))
                what.append(f"{kind} {sensors[sensor_faults[t][-1][1]].name}")
        faults.append(", ".join(what) or "none")
    truth = w.simulate(offsets)

    readings = np.empty((batch, len(sensors)))
    for j, s in enumerate(sensors):
        readings[:, j] = truth[s.node] + s.sigma * par.normal(size=batch)
    for t in range(batch):
        for kind, j in sensor_faults[t]:
            n = sensors[j].node
            if kind == "bias":
                size = max(sensors[j].sigma, 0.01 * scale[n]) * par.uniform(1.0, 10.0)
                readings[t, j] += par.choice([-1, 1]) * size
            else:  # stuck at a random value of the node's size
                readings[t, j] = par.choice([-1, 1]) * scale[n] * par.uniform(0.5, 2.0)
    readings[par.random(readings.shape) < 0.08] = np.nan
    for t in np.flatnonzero(par.random(batch) < 0.1):  # a whole node unobserved
        n = w.nodes[int(par.integers(len(w.nodes)))]
        readings[t, [j for j, s in enumerate(sensors) if s.node == n]] = np.nan

    noise = np.array([0.03 * scale[n] for n in w.nodes])
    size = np.array([scale[n] for n in w.nodes])
    return RandomCase(
        declared=Model(comps, sensors, groups, nodes=w.nodes),
        readings=readings,
        params=w.params,
        pfa=np.exp(par.uniform(np.log(1e-4), np.log(0.2), len(w.nodes))),
        ft=noise * par.uniform(2.0, 8.0, len(w.nodes)),
        percent=100 * noise / size * par.uniform(2.0, 8.0, len(w.nodes)),
        faults=faults,
        loop=loop,
    )
