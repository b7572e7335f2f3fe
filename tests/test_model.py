"""Model declaration and build: validation errors, jacfwd variances of library components."""

import jax.numpy as jnp
import numpy as np
import pytest

from scs_jax.diagnosis import diagnose
from scs_jax.model import Adder, Function, Gain, Group, Linear, Model, Relation, Sensor
from scs_jax.modes.one_pass import propagate


def _values_at(model, readings, target):
    """(means, variances, valid) of the relation messages into node `target`."""
    vals = propagate(model, jnp.asarray(readings), jnp.zeros(model.n_objects, bool))
    ids = np.array([i for i in model.slots[model.node_index(target)] if i >= model.n_sensors])
    return vals.mean[ids], vals.variance[ids], vals.valid[ids]


def test_gain_variances_forward_and_reverse():
    m = Model(
        [Gain("g", "x", "y", k=3.0, q=0.5)], [Sensor("sx", "x", 0.2), Sensor("sy", "y", 0.4)]
    ).build()
    mean, var, ok = _values_at(m, [1.0, 3.1], "y")
    assert bool(ok[0]) and float(mean[0]) == pytest.approx(3.0)
    assert float(var[0]) == pytest.approx(9 * 0.04 + 0.5, rel=1e-12)
    mean, var, ok = _values_at(m, [1.0, 3.1], "x")
    assert float(mean[0]) == pytest.approx(3.1 / 3)
    assert float(var[0]) == pytest.approx(0.16 / 9 + 0.5 / 9, rel=1e-12)


def test_adder_variances_both_reverses():
    m = Model(
        [Adder("a", ("x1", "x2"), "y", q=0.1)],
        [Sensor("s1", "x1", 0.1), Sensor("s2", "x2", 0.2), Sensor("sy", "y", 0.3)],
    ).build()
    r = [1.0, 2.0, 3.5]
    mean, var, _ = _values_at(m, r, "y")
    assert float(mean[0]) == pytest.approx(3.0) and float(var[0]) == pytest.approx(0.05 + 0.1)
    mean, var, _ = _values_at(m, r, "x1")
    assert float(mean[0]) == pytest.approx(1.5) and float(var[0]) == pytest.approx(0.13 + 0.1)
    mean, var, _ = _values_at(m, r, "x2")
    assert float(mean[0]) == pytest.approx(2.5) and float(var[0]) == pytest.approx(0.10 + 0.1)


def test_linear_variances_and_reverse_pattern():
    A = np.array([[2.0, -1.0], [0.0, 4.0]])
    m = Model(
        [Linear("L", ("a", "b"), ("c", "d"), A, b=[1.0, -2.0], q=[0.3, 0.2])],
        [
            Sensor("sa", "a", 0.1),
            Sensor("sb", "b", 0.2),
            Sensor("sc", "c", 0.5),
            Sensor("sd", "d", 0.7),
        ],
    ).build()
    r = [1.0, 2.0, 1.2, 6.3]
    mean, var, _ = _values_at(m, r, "c")
    assert float(mean[0]) == pytest.approx(1.0) and float(var[0]) == pytest.approx(
        4 * 0.01 + 0.04 + 0.3, rel=1e-12
    )
    # Into a: one reverse, from row 0 (A[1, 0] = 0): a = (c − 1 + b) / 2.
    mean, var, _ = _values_at(m, r, "a")
    assert mean.shape == (1,)
    assert float(mean[0]) == pytest.approx((1.2 - 1 + 2.0) / 2)
    assert float(var[0]) == pytest.approx((0.25 + 0.04) / 4 + 0.3 / 4, rel=1e-12)
    # Into b: from row 0, b = (2a + 1 − c), and from row 1, b = (d + 2) / 4.
    mean, var, _ = _values_at(m, r, "b")
    np.testing.assert_allclose(mean, [2 + 1 - 1.2, (6.3 + 2) / 4])
    np.testing.assert_allclose(var, [4 * 0.01 + 0.25 + 0.3, 0.49 / 16 + 0.2 / 16], rtol=1e-12)


def test_function_variance_is_jacobian_sandwich_plus_callable_q():
    f = Function(
        "prod",
        ("x", "y"),
        ("z",),
        lambda x, y: x * y,
        q=lambda x, y: 0.01 * x**2,
        reverse=[Relation(("z", "y"), "x", lambda z, y: z / y)],
    )
    m = Model([f], [Sensor("sx", "x", 0.1), Sensor("sy", "y", 0.2), Sensor("sz", "z", 0.3)]).build()
    mean, var, _ = _values_at(m, [2.0, 3.0, 6.2], "z")
    assert float(mean[0]) == pytest.approx(6.0)
    assert float(var[0]) == pytest.approx(9 * 0.01 + 4 * 0.04 + 0.04, rel=1e-12)
    mean, var, _ = _values_at(m, [2.0, 3.0, 6.2], "x")
    assert float(mean[0]) == pytest.approx(6.2 / 3)
    assert float(var[0]) == pytest.approx(0.09 / 9 + (6.2 / 9) ** 2 * 0.04, rel=1e-12)


def test_exact_sensor_propagates_zero_variance_through_noiseless_gain():
    m = Model([Gain("g", "x", "y", k=2.0)], [Sensor("sx", "x", 0.0)]).build()
    _, var, ok = _values_at(m, [1.5], "y")
    assert bool(ok[0]) and float(var[0]) == 0.0


def test_compiled_model_exposes_names():
    m = Model(
        [Gain("g1", "a", "b", 1.0), Gain("g2", "b", "c", 1.0)],
        [Sensor("sa", "a", 1.0), Sensor("sc", "c", 1.0)],
        [Group("both", ("g1", "g2"))],
    ).build()
    assert m.node_names == ("a", "b", "c")
    assert m.sensor_names == ("sa", "sc") and m.component_names == ("g1", "g2")
    assert m.candidate_names == ("g1", "g2", "sa", "sc", "both")


@pytest.mark.parametrize(
    ("build", "match"),
    [
        (
            lambda: Model([Gain("g", "a", "b", 1.0)], [Sensor("s", "zz", 1.0)]),
            "Sensor 's' is attached to node 'zz'",
        ),
        (
            lambda: Model([Gain("g", "a", "b", 1.0)], nodes=("a", "b", "c")),
            "Node 'c' is not connected",
        ),
        (
            lambda: Model([Gain("g", "a", "b", 1.0)], nodes=("a",)),
            "Component 'g' names unknown node 'b'",
        ),
        (lambda: Model([Gain("g", "a", "b", 1.0), Gain("g", "b", "c", 1.0)]), "Duplicate name 'g'"),
        (lambda: Model([Gain("g", "a", "b", 1.0)], [Sensor("g", "a", 1.0)]), "Duplicate name 'g'"),
        (
            lambda: Model([Gain("g", "a", "b", 1.0)], [Sensor("s", "a", -1.0)]),
            "Sensor 's': sigma must be a finite",
        ),
        (
            lambda: Model([Gain("g", "a", "b", 1.0)], [Sensor("s", "a", float("nan"))]),
            "Sensor 's': sigma must be a finite",
        ),
        (
            lambda: Model([Gain("g", "a", "b", 1.0)], groups=[Group("grp", ("g", "nope"))]),
            "Group 'grp' names unknown object 'nope'",
        ),
        (
            lambda: Model([Function("f", ("a",), ("b",), lambda a: jnp.stack([a, a]))]),
            "Relation 'f: a -> b': its function must return one scalar",
        ),
        (
            lambda: Model([Function("f", ("a",), ("b", "c"), lambda a: (a,))]),
            "Relation 'f: a -> c': its function failed",
        ),
        (lambda: Model([Gain("g", "a", "a", 1.0)]), "Component 'g' uses a node twice"),
        (lambda: Model([]), "Model has no components and no sensors"),
    ],
)
def test_malformed_models_raise_naming_the_object(build, match):
    with pytest.raises(ValueError, match=match):
        build().build()


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (
            lambda: Linear("L", ("a", "b"), ("c",), np.ones((2, 2))),
            r"Linear 'L': A has shape \(2, 2\) but the component has 1 outputs and 2 inputs",
        ),
        (lambda: Gain("g", ("a", "b"), "c", 1.0), "Gain 'g' takes one input"),
        (lambda: Adder("add", ("a",), "c"), "Adder 'add' needs at least two"),
        (lambda: Gain("g", "a", "b", 1.0, q=-1.0), "Component 'g': q must be"),
        (
            lambda: Function("f", ("a",), ("b",), lambda a: a, q=(0.0, 1.0)),
            "Function 'f': q needs one entry per output",
        ),
    ],
)
def test_malformed_components_raise_at_construction(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_propagation_loop_builds_and_one_pass_refuses_it_naming_it():
    # a feeds two gains whose outputs meet at an adder: with reverses, messages circulate.
    comps = [Gain("g1", "a", "b", 2.0), Gain("g2", "a", "c", 3.0), Adder("add", ("b", "c"), "d")]
    model = Model(comps, [Sensor("sa", "a", 1.0), Sensor("sd", "d", 1.0)]).build()
    assert model.loop is not None
    z = np.array([[1.0, 5.0]])
    with pytest.raises(ValueError, match=r"Propagation loop: .*'g1: .*'add: .*mode='global'"):
        diagnose(model, z)
    # The global mode needs no cut: d = 5 a is the one redundancy (dof 1), and
    # D = (z_d − 5 z_a)² / (σ_d² + 25 σ_a²) by hand.
    z = np.array([[1.0, 5.0], [1.0, 7.0]])
    stats = diagnose(model, z, mode="global").nodes
    np.testing.assert_array_equal(np.asarray(stats.dof)[:, 0], [1, 1])
    np.testing.assert_allclose(np.asarray(stats.statistic)[:, 0], [0.0, 4.0 / 26.0], atol=1e-12)


def test_loop_without_reverse_messages_is_fine():
    comps = [
        Gain("g1", "a", "b", 2.0),
        Gain("g2", "a", "c", 3.0),
        Linear("add", ("b", "c"), ("d",), np.ones((1, 2)), reverse=False),
    ]
    m = Model(comps, [Sensor("sa", "a", 1.0), Sensor("sd", "d", 1.0)]).build()
    assert m.n_nodes == 4
