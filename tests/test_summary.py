"""`CompiledModel.summary()` and its short repr, against models counted by hand."""

from __future__ import annotations

import equinox as eqx

from scs_jax.examples.adder_gains import adder_gains
from scs_jax.model import AbstractComponent, Gain, Model, Relation, Sensor


def test_repr_is_one_line_of_sizes():
    assert repr(adder_gains()) == (
        "CompiledModel(3 components, 5 sensors, 0 groups, 5 nodes, 7 relations)"
    )


def test_summary_of_the_adder_and_gains_counted_by_hand():
    # u: its sensor + gain_1's reverse; m: sensor + gain_1 + adder's reverse; w, n
    # likewise with gain_2; s: sensor + adder. Kinds: gain forward, gain reverse (both
    # gains), adder forward, and the adder's two reverses (into m, into n): 5.
    text = adder_gains().summary()
    rows = {line.split()[0]: line.split()[1:] for line in text.splitlines()[4:9]}
    assert rows == {
        "u": ["2", "1", "u_sensor"],
        "m": ["3", "2", "m_sensor"],
        "w": ["2", "1", "w_sensor"],
        "n": ["3", "2", "n_sensor"],
        "s": ["2", "1", "s_sensor"],
    }
    assert "5 kinds of relation" in text and "nodes tested: 5 of 5" in text
    assert text.rstrip().endswith("warnings: none")


class _OnePort(AbstractComponent):
    """Reads `a` only, though `z` is one of its ports."""

    name: str = eqx.field(static=True)
    inputs: tuple[str, ...] = eqx.field(static=True)
    outputs: tuple[str, ...] = eqx.field(static=True)

    def relations(self):
        return (Relation(("a",), "b", lambda x: 3 * x),)


def test_summary_warns_of_untested_nodes_and_useless_sensors():
    model = Model(
        [_OnePort("p", ("a", "z"), ("b",)), Gain("g", "b", "c", 2.0, reverse=False)],
        [Sensor("sb", "b", 0.1), Sensor("sz", "z", 0.1)],
    ).build()
    text = model.summary()
    assert "node 'a' has no value (no sensor, no relation into it)" in text
    assert "node 'c' has one value: it is never tested" in text
    assert "node 'z' has one value: it is never tested" in text
    assert "sensor 'sz' adds nothing" in text
    assert "sensor 'sb'" not in text  # b has its reading and p's output
    assert "nodes tested: 1 of 4" in text
