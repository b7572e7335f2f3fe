"""Hierarchical models (thesis §2.2.3, Appendix B ModelSwitchLevel): `scs_jax.hierarchy`.

The hand model: power → pump → flow → pipe → out, sensors at power, flow and out. The
pump is a subsystem: motor (power → speed, ×2) then impeller (speed → flow, ×3) with an
internal speed sensor; its aggregate gain ×6 is exactly their composition, and both its
ports carry a sensor the sub-model shares. Faults are large against σ and the P(FA) is
small (1e-6), so no verdict sits near a threshold: the comparisons with the flat model
are exact on every trial, not rates.
"""

import equinox as eqx
import numpy as np
import pytest

import scs_jax
from scs_jax import AbstractComponent, Gain, Group, Model, Relation, Sensor
from scs_jax.hierarchy import CompiledHierarchy, Hierarchy, Subsystem, diagnose_hierarchy, flatten

SIGMA, PFA = 0.01, 1e-6
KM, KI, KP = 2.0, 3.0, 0.5
SENSORS = ("power_sensor", "flow_sensor", "out_sensor", "pump/speed_sensor")


def pump_parts():
    pump = Gain("pump", "power", "flow", KM * KI)
    pipe = Gain("pipe", "flow", "out", KP)
    inside = Model(
        [Gain("motor", "in", "speed", KM), Gain("impeller", "speed", "out", KI)],
        [Sensor("p_in", "in", SIGMA), Sensor("speed_sensor", "speed", SIGMA)]
        + [Sensor("q_out", "out", SIGMA)],
    )
    shared = {"p_in": "power_sensor", "q_out": "flow_sensor"}
    sub = Subsystem(pump, inside, {"in": "power", "out": "flow"}, shared)
    sensors = [Sensor(n, n.split("_")[0], SIGMA) for n in SENSORS[:3]]
    return pump, pipe, inside, sub, sensors


@pytest.fixture(scope="module")
def h() -> CompiledHierarchy:
    pump, pipe, _, sub, sensors = pump_parts()
    return Hierarchy([pump, pipe], sensors, subsystems=[sub]).build()


@pytest.fixture(scope="module")
def flat(h):
    return flatten(h)


def readings(power, km=KM, ki=KI, kp=KP, bias=None, *, seed=0):
    """[n, 4] noisy readings in SENSORS order; gains may be [n] arrays (faults)."""
    power = np.asarray(power, dtype=float)
    speed = km * power
    flow = ki * speed
    out = kp * flow
    x = np.stack([power, flow, out, speed], axis=1)
    x = x + SIGMA * np.random.default_rng(seed).standard_normal(x.shape)
    return x if bias is None else x + bias


N = 32  # trials per fault class


def monte_carlo(seed=1):
    """{class: [N, 4]} readings with random fault sizes: a gain off by 20-50 %, or a
    sensor bias of 40-100 σ."""
    rng = np.random.default_rng(seed)
    p = rng.uniform(0.5, 2.0, N)
    up = np.where(rng.random(N) < 0.5, rng.uniform(1.2, 1.5, N), rng.uniform(0.5, 0.8, N))

    def bias(column):
        b = np.zeros((N, 4))
        b[:, column] = rng.uniform(0.4, 1.0, N) * rng.choice([-1.0, 1.0], N)
        return b

    return {
        "motor": readings(p, km=KM * up, seed=seed),
        "impeller": readings(p, ki=KI * up, seed=seed + 1),
        "pipe": readings(p, kp=KP * up, seed=seed + 2),
        "power_sensor": readings(p, bias=bias(0), seed=seed + 3),
        "flow_sensor": readings(p, bias=bias(1), seed=seed + 4),
        "out_sensor": readings(p, bias=bias(2), seed=seed + 5),
    }


def names(diag, path_names):
    return [frozenset(np.asarray(path_names)[row]) for row in np.asarray(diag.suspects)]


def test_hierarchy_impeller_fault_descends_to_the_impeller(h):
    x = readings([1.0, 1.5], ki=KI * 1.3)
    d = diagnose_hierarchy(h, x, pfa=PFA)
    for t in range(2):
        assert "pump" in d.top.suspect_names(t)  # top level: the pump, among others
        assert d.top.suspect_names(t) == ["pump", "power_sensor"]
        # inside the pump: the impeller, or the flow sensor its model cannot check
        assert d.subs["pump"].suspect_names(t) == ["impeller", "q_out"]
        # the top level's pipe and out sensor confirm the flow sensor: the impeller alone
        assert d.suspect_names(t) == ["pump/impeller"]
    assert d.path_names[:5] == ("pump", "pipe", "power_sensor", "flow_sensor", "out_sensor")
    assert np.all(d.detected) and np.all(d.isolated)
    assert d.suspect_names(-2) == d.suspect_names(0)
    with pytest.raises(IndexError, match=r"trial 2 is outside this batch of 2 trials"):
        d.suspect_names(2)


def test_hierarchy_equals_flat_model_on_monte_carlo_fault_classes(h, flat):
    batches = monte_carlo()
    x = np.concatenate(list(batches.values()))
    d = diagnose_hierarchy(h, x, pfa=PFA)
    f = scs_jax.diagnose(flat, x, pfa=PFA)
    hier, fl = names(d, d.path_names), names(f, f.candidate_names)
    faulty = {"motor": "pump/motor", "impeller": "pump/impeller", "pipe": "pipe"}
    for c, cls in enumerate(batches):
        rows = slice(c * N, (c + 1) * N)
        # the flat model resolves every trial to parts of the pump or to top-level objects
        assert all(s and all(n.startswith("pump/") or "/" not in n for n in s) for s in fl[rows])
        assert hier[rows] == fl[rows], cls
        assert all(faulty.get(cls, cls) in s for s in hier[rows]), cls
    # the verdicts the flat model gives, class by class (noise-free logic, every trial)
    assert hier[0] == {"pump/motor", "power_sensor"}
    assert hier[N] == {"pump/impeller"}
    assert hier[2 * N] == {"pipe", "out_sensor"}
    assert hier[4 * N] == {"flow_sensor"}


def test_hierarchy_differs_where_the_top_level_cannot_see_the_fault(h, flat):
    # An internal sensor fault: the speed sensor is read only by the pump's inside, so
    # the top model is consistent, nothing descends, and the hierarchy misses what the
    # flat model isolates. Likewise a compensating pair (motor ×1.25, impeller ×0.8):
    # the aggregate ×6 still holds, so the top level sees nothing; the flat model sees
    # the speed node disagree (and, with single candidates, blames the speed sensor).
    bias = np.zeros((1, 4))
    bias[0, 3] = 0.5
    x = np.concatenate([readings([1.0], bias=bias), readings([1.0], km=KM * 1.25, ki=KI * 0.8)])
    d = diagnose_hierarchy(h, x, pfa=PFA)
    f = scs_jax.diagnose(flat, x, pfa=PFA)
    assert not np.any(d.detected) and not np.any(d.descended)
    assert np.all(f.detected)
    assert f.suspect_names(0) == f.suspect_names(1) == ["pump/speed_sensor"]


def test_hierarchy_differs_where_a_port_has_no_reading(h, flat):
    # The flow reading is missing (NaN): the pump's output port has no value inside the
    # sub-model, which therefore cannot check its impeller and detects nothing, so
    # "pump" keeps its top-level verdict, with the pipe and both sensors that break the
    # top-level chain. The flat model has the rest of the parent's redundancy: the out
    # sensor, carried back through the pipe's reverse relation to the flow node, checks
    # the impeller against the speed sensor, which names the impeller and clears the
    # power sensor (the speed sensor confirms it through the motor).
    x = readings([1.0, 1.5], ki=KI * 1.3)
    x[:, 1] = np.nan
    d = diagnose_hierarchy(h, x, pfa=PFA)
    f = scs_jax.diagnose(flat, x, pfa=PFA)
    assert d.descended[0, 0] and not d.subs["pump"].detected[0]
    assert d.suspect_names(0) == ["pump", "pipe", "power_sensor", "out_sensor"]
    assert f.suspect_names(0) == ["pump/impeller", "pipe", "out_sensor"]
    # descend="isolated" (the thesis's rule) does not descend: the pipe is a co-suspect
    iso = diagnose_hierarchy(h, x, pfa=PFA, descend="isolated")
    assert not iso.descended[0, 0] and iso.subs["pump"] is None
    assert iso.suspect_names(0) == d.top.suspect_names(0)


def test_hierarchy_readings_routing(h, flat):
    assert h.sensor_names == SENSORS
    assert flat.sensor_names == h.sensor_names
    assert flat.component_names == ("pump/motor", "pump/impeller", "pipe")
    assert set(flat.node_names) == {"power", "pump/speed", "flow", "out"}
    x = readings([1.0, 2.0])
    inside = h.level_readings(x, "pump")  # p_in, speed_sensor, q_out
    assert h.subs["pump"].sensor_names == ("p_in", "speed_sensor", "q_out")
    np.testing.assert_array_equal(inside, x[:, [0, 3, 1]])  # shared columns: the parent's
    np.testing.assert_array_equal(h.level_readings(x), x[:, :3])
    # one bias on the shared flow sensor reaches both levels
    bias = np.zeros((2, 4))
    bias[:, 1] = 0.5
    assert np.all(h.level_readings(x + bias, "pump")[:, 2] - inside[:, 2] == 0.5)


def test_hierarchy_descends_only_where_needed(h, flat):
    batches = monte_carlo(seed=7)
    del batches["out_sensor"]  # keep the batch shape of the test above (one compile)
    nominal = readings(np.linspace(0.5, 2.0, N), seed=9)
    x = np.concatenate([nominal, *batches.values()])
    d = diagnose_hierarchy(h, x, pfa=PFA)
    pump = np.asarray(d.top.suspects)[:, d.top.candidate_names.index("pump")]
    np.testing.assert_array_equal(d.descended[:, 0], pump)
    # the sub-model saw only those rows: its Diagnosis has exactly that many
    assert d.subs["pump"].suspects.shape[0] == pump.sum() == 3 * N  # motor, impeller, power
    n_top, n_sub = len(h.entries[0]), len(h.entries[1])
    expect = np.asarray(d.detected) * n_top + pump * n_sub
    np.testing.assert_array_equal(d.candidates_evaluated, expect)
    assert not np.any(d.detected[:N]) and np.all(d.candidates_evaluated[:N] == 0)
    assert np.all(d.candidates_evaluated[N:] >= n_top)
    f = scs_jax.diagnose(flat, x, pfa=PFA)  # the flat model: all its candidates each time
    flat_count = np.asarray(f.detected) * len(flat.candidate_names)
    assert d.candidates_evaluated.sum() < flat_count.sum() * 1.5


def test_hierarchy_flatten_groups_and_renamed_components():
    class Doubler(AbstractComponent):  # its relation names nodes by fields of its own
        name: str = eqx.field(static=True)
        inputs: tuple[str, ...] = eqx.field(static=True)
        outputs: tuple[str, ...] = eqx.field(static=True)
        src: str = eqx.field(static=True)
        dst: str = eqx.field(static=True)

        def relations(self):
            return (Relation((self.src,), self.dst, lambda v: 2 * v),)

    pump, pipe, _, _, sensors = pump_parts()
    inside = Model(
        [
            Doubler("motor", ("in",), ("speed",), "in", "speed"),
            Gain("impeller", "speed", "out", KI),
        ],
        [Sensor("q_out", "out", SIGMA), Sensor("speed_sensor", "speed", SIGMA)],
        [Group("inner", ("motor", "q_out"))],
    )
    sub = Subsystem(pump, inside, {"in": "power", "out": "flow"}, {"q_out": "flow_sensor"})
    hh = Hierarchy(
        [pump, pipe], sensors, [Group("line", ("pump", "pipe"))], subsystems=[sub]
    ).build()
    f = flatten(hh)
    assert f.sensor_names == hh.sensor_names == (*SENSORS[:3], "pump/speed_sensor")
    groups = dict(zip(f.group_names, f.group_members, strict=True))
    assert [f.object_names[i] for i in groups["line"]] == ["pump/motor", "pump/impeller", "pipe"]
    assert [f.object_names[i] for i in groups["pump/inner"]] == ["pump/motor", "flow_sensor"]
    labels = {r.label for r in f.relations}
    assert "pump/motor: power -> pump/speed" in labels
    # the group {motor, q_out} is one path whose top-level image {pump, flow_sensor} is
    # no single candidate: it joins the top model's candidates
    assert "pump/inner" in hh.path_names and ("pump", "flow_sensor") in hh.entries[0]


def test_hierarchy_bad_input():
    pump, pipe, inside, sub, sensors = pump_parts()

    def build(*subs, comps=(pump, pipe)):
        return Hierarchy(comps, sensors, subsystems=subs).build()

    shared = {"p_in": "power_sensor"}
    with pytest.raises(ValueError, match="port 'inn' is not a node of its model"):
        build(Subsystem(pump, inside, {"inn": "power", "out": "flow"}))
    with pytest.raises(ValueError, match="sub-model node 'in' is bound twice"):
        build(Subsystem(pump, inside, [("in", "power"), ("in", "flow")]))
    with pytest.raises(ValueError, match="parent node 'power' is bound to two sub-model nodes"):
        build(Subsystem(pump, inside, {"in": "power", "speed": "power", "out": "flow"}))
    with pytest.raises(ValueError, match=r"node\(s\) \['flow'\] are bound to no node"):
        build(Subsystem(pump, inside, {"in": "power"}))
    with pytest.raises(ValueError, match="bound to 'out', which is not a node of its component"):
        build(Subsystem(pump, inside, {"in": "power", "out": "out"}))
    with pytest.raises(ValueError, match="shared names 'p_out', not a sensor of its model"):
        build(Subsystem(pump, inside, {"in": "power", "out": "flow"}, {"p_out": "power_sensor"}))
    with pytest.raises(ValueError, match="'power_s', not a sensor of the top model"):
        build(Subsystem(pump, inside, {"in": "power", "out": "flow"}, {"p_in": "power_s"}))
    with pytest.raises(ValueError, match="is at 'in', which is not the port bound to"):
        build(Subsystem(pump, inside, {"in": "power", "out": "flow"}, {"p_in": "flow_sensor"}))
    with pytest.raises(ValueError, match="is not a component of the top model"):
        renamed = Gain("pump_2", "power", "flow", KM * KI)
        build(Subsystem(pump, inside, {"in": "power", "out": "flow"}), comps=(renamed, pipe))
    with pytest.raises(ValueError, match="one reading has one sigma"):
        other = Model(inside.components, [Sensor("p_in", "in", 2 * SIGMA)])
        build(Subsystem(pump, other, {"in": "power", "out": "flow"}, shared))
    nested = Hierarchy([Gain("g", "in", "out", 1.0)], subsystems=[])
    with pytest.raises(ValueError, match="one level of sub-models is supported"):
        Subsystem(pump, nested, {"in": "power", "out": "flow"})
    h = build(sub)
    x = readings([1.0])
    with pytest.raises(ValueError, match=r"readings must have shape \[batch, n_sensors=4\]"):
        diagnose_hierarchy(h, x[:, :3])
    with pytest.raises(ValueError, match="descend must be 'suspect' or 'isolated'"):
        diagnose_hierarchy(h, x, descend="always")
    with pytest.raises(ValueError, match="sets 'candidates' itself"):
        diagnose_hierarchy(h, x, candidates="pairs")
    with pytest.raises(ValueError, match="params names unknown component 'rotor' of subsystem"):
        diagnose_hierarchy(h, x, params={"pump/rotor": {"k": np.ones(1)}})


def test_hierarchy_alike_subsystems_share_one_call_and_a_sensor():
    # Two pumps in series, power → pump_a → mid → pump_b → flow → pipe → out: their
    # insides differ only in gains, so one diagnose call takes both (per-trial gains),
    # and the mid sensor is the output port of one and the input port of the other.
    def inside(km, ki):
        return Model(
            [Gain("motor", "in", "speed", km), Gain("impeller", "speed", "out", ki)],
            [Sensor("p_in", "in", SIGMA), Sensor("speed_sensor", "speed", SIGMA)]
            + [Sensor("q_out", "out", SIGMA)],
        )

    pump_a, pump_b = Gain("pump_a", "power", "mid", 6.0), Gain("pump_b", "mid", "flow", 0.5)
    pipe = Gain("pipe", "flow", "out", KP)
    sensors = [Sensor(f"{n}_sensor", n, SIGMA) for n in ("power", "mid", "flow", "out")]
    ports = {"in": "power", "out": "mid"}, {"in": "mid", "out": "flow"}
    subs = [
        Subsystem(
            pump_a, inside(2.0, 3.0), ports[0], {"p_in": "power_sensor", "q_out": "mid_sensor"}
        ),
        Subsystem(
            pump_b, inside(0.25, 2.0), ports[1], {"p_in": "mid_sensor", "q_out": "flow_sensor"}
        ),
    ]
    hh = Hierarchy([pump_a, pump_b, pipe], sensors, subsystems=subs).build()
    assert hh.alike == (((0, 1), ((0, "k"), (1, "k"))),)
    f = flatten(hh)
    rng = np.random.default_rng(3)
    p = rng.uniform(0.5, 2.0, 2 * N)
    ki_a = np.where(np.arange(2 * N) < N, 3.0 * 1.3, 3.0)  # impeller a, then impeller b
    ki_b = np.where(np.arange(2 * N) < N, 2.0, 2.0 * 0.7)
    speed_a = 2.0 * p
    mid = ki_a * speed_a
    speed_b = 0.25 * mid
    flow = ki_b * speed_b
    x = np.stack([p, mid, flow, KP * flow, speed_a, speed_b], axis=1)
    x = x + SIGMA * rng.standard_normal(x.shape)
    assert hh.sensor_names[4:] == ("pump_a/speed_sensor", "pump_b/speed_sensor")
    d = diagnose_hierarchy(hh, x, pfa=PFA)
    fd = scs_jax.diagnose(f, x, pfa=PFA)
    assert names(d, d.path_names) == names(fd, f.candidate_names)
    assert d.suspect_names(0) == ["pump_a/impeller"]
    assert d.suspect_names(N) == ["pump_b/impeller"]
    # params by path: with pump_b's true (faulty) impeller gain its inside is consistent
    # again, so "pump_b" keeps its top-level verdict
    k = np.where(np.arange(2 * N) < N, 2.0, 2.0 * 0.7)
    given = diagnose_hierarchy(hh, x, pfa=PFA, params={"pump_b/impeller": {"k": k}})
    assert given.suspect_names(0) == ["pump_a/impeller"]
    assert "pump_b" in given.suspect_names(N) and "pump_b/impeller" not in given.suspect_names(N)
    # the shared mid sensor: one column, read by both sub-models
    np.testing.assert_array_equal(hh.level_readings(x, "pump_a")[:, 2], x[:, 1])
    np.testing.assert_array_equal(hh.level_readings(x, "pump_b")[:, 0], x[:, 1])


@pytest.mark.slow  # ~20 s of global-mode compilation on 2 cores
def test_hierarchy_global_mode_matches_flat_global(h, flat):
    x = np.concatenate([readings([1.0], ki=KI * 1.3), readings([1.5], km=KM * 1.3)])
    d = diagnose_hierarchy(h, x, pfa=PFA, mode="global")
    f = scs_jax.diagnose(flat, x, pfa=PFA, mode="global")
    assert names(d, d.path_names) == names(f, flat.candidate_names)
    assert d.suspect_names(0) == ["pump/impeller"]
    assert d.suspect_names(1) == ["power_sensor", "pump/motor"]


def test_hierarchy_pfa_by_node_path(h):
    # a sub-level node by path: a loose P(FA) at the pump's speed node rejects the
    # inside's noise-level disagreement there on every descended trial
    x = readings([1.0, 1.5], ki=KI * 1.3)
    strict = diagnose_hierarchy(h, x, pfa={"pump/speed": PFA, "flow": PFA, "power": PFA})
    assert strict.suspect_names(0) == ["pump/impeller"]
    loose = diagnose_hierarchy(h, x, pfa={"pump/speed": 1 - 1e-9, "flow": PFA, "power": PFA})
    sub = loose.subs["pump"]
    assert np.all(np.asarray(sub.nodes.reject)[:, sub.node_names.index("speed")])


def test_hierarchy_spacecraft_thrusters_as_valve_and_chamber():
    import jax

    from scs_jax.apps.spacecraft import SpacecraftParams, sensor_names
    from scs_jax.apps.spacecraft.hierarchical import (
        chamber_failed,
        concat_inside,
        faulty_parts,
        hierarchical_spacecraft,
        no_inside_fault,
        pressure_bias,
        simulate_hierarchical,
        valve_stuck,
    )

    params = SpacecraftParams()
    hs = hierarchical_spacecraft(params)
    pressures = tuple(f"thruster_{i}/pressure" for i in range(1, 12))
    assert hs.sensor_names == sensor_names(params) + pressures
    assert flatten(hs).sensor_names == hs.sensor_names
    inside = hs.subs["thruster_5"]
    assert inside.component_names == ("valve", "chamber")
    assert dict(hs.ports[4]) == {"cmd": "c5", "Fy": "F5y", "Fz": "F5z", "T": "T5"}
    assert dict(hs.shared[4]) == {"cmd": "cmd_5", "temp": "temp_5"}
    # thrusters 1-3 act on x, 4-11 on y and z: two sub-model calls, per-trial directions
    assert [m for m, _ in hs.alike] == [(0, 1, 2), tuple(range(3, 11))]
    faults = concat_inside(
        no_inside_fault(2), valve_stuck(2, 5), chamber_failed(2, 5), pressure_bias(2, 5, 0.1)
    )
    x = simulate_hierarchical(params, jax.random.split(jax.random.key(0), 8), faults)
    assert x.shape == (8, len(hs.sensor_names))
    p5, t5 = x[:, hs.sensor_names.index(pressures[4])], x[:, hs.sensor_names.index("temp_5")]
    np.testing.assert_allclose(p5, [1, 1, 0, 0, 1, 1, 1.1, 1.1], atol=0.05)
    np.testing.assert_allclose(t5, [400, 400, 300, 300, 300, 300, 400, 400], atol=25)
    assert faulty_parts(faults)[::2] == [
        (),
        ("thruster_5/valve",),
        ("thruster_5/chamber",),
        ("thruster_5/pressure",),
    ]
