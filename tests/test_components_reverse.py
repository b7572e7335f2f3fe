"""Reverse relations that a user can switch off (Gain, Adder), and the hints for relation
functions that cannot be traced."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import scs_jax as scs
from scs_jax._testing import components

explain_trace_error = components.explain_trace_error


def _targets(component) -> list[tuple[tuple[str, ...], str]]:
    return [(r.sources, r.target) for r in component.relations()]


def test_gain_reverse_false_keeps_only_the_forward_relation():
    assert _targets(scs.Gain("g", "x", "y", k=2.0)) == [(("x",), "y"), (("y",), "x")]
    assert _targets(scs.Gain("g", "x", "y", k=2.0, reverse=False)) == [(("x",), "y")]
    assert _targets(scs.Gain("g", "x", "y", k=0.0)) == [(("x",), "y")]  # k = 0: no reverse


def test_adder_reverse_false_keeps_only_the_sum():
    both = scs.Adder("a", ("u", "v"), "w")
    assert _targets(both) == [(("u", "v"), "w"), (("w", "v"), "u"), (("w", "u"), "v")]
    forward = scs.Adder("a", ("u", "v"), "w", q=0.1, reverse=False)
    assert isinstance(forward, scs.Linear)
    assert _targets(forward) == [(("u", "v"), "w")]
    np.testing.assert_array_equal(forward.q, [0.1])


@pytest.mark.parametrize("reverse", [True, False])
def test_reverse_false_stops_values_flowing_back(reverse):
    # x (sensed) -> gain -> y (sensed) -> adder with z (sensed) -> w (sensed).
    model = scs.Model(
        [
            scs.Gain("g", "x", "y", k=2.0, reverse=reverse),
            scs.Adder("a", ("y", "z"), "w", reverse=reverse),
        ],
        sensors=[scs.Sensor(f"s_{n}", n, 0.1) for n in ("x", "y", "z", "w")],
    ).build()
    readings = np.array([[1.0, 2.0, 0.5, 2.5]])
    stats = scs.detect(model, readings, pfa=0.01)
    dof = dict(zip(model.node_names, np.asarray(stats.dof[0]).tolist(), strict=True))
    if reverse:  # every node also gets the values propagated back from downstream
        assert dof == {"x": 1, "y": 2, "z": 1, "w": 1}
    else:  # only forward: x and z see their sensor alone
        assert dof == {"x": 0, "y": 1, "z": 0, "w": 1}
    assert not bool(stats.reject.any())


def _trace_error(fn) -> Exception:
    with pytest.raises(Exception) as info:
        jax.eval_shape(fn, jax.ShapeDtypeStruct((), jnp.float64))
    return info.value


def _branch(x):
    if x > 0:
        return x
    return -x


def test_hint_for_numpy_on_a_tracer():
    message = explain_trace_error(_trace_error(lambda x: np.sin(x)))
    assert message.startswith(
        "it called NumPy on a traced value: use jax.numpy (jnp) inside relation functions "
        "(jnp.sin, not np.sin)"
    )
    assert "The numpy.ndarray conversion method __array__() was called on traced" in message


def test_hint_for_a_python_if_on_a_tracer():
    message = explain_trace_error(_trace_error(_branch))
    assert message.startswith("it branched with a Python `if` (or `and`/`or`/`not`) on a")
    assert "use jnp.where(condition, value_if_true, value_if_false)" in message
    assert "Attempted boolean conversion of traced array" in message


def test_hint_for_a_python_number_from_a_tracer():
    message = explain_trace_error(_trace_error(lambda x: float(x) * 2.0))
    assert message.startswith("it turned a traced value into a Python number (float(), int(),")


def test_other_errors_are_passed_through_unchanged():
    assert explain_trace_error(ValueError("k must be finite")) == "k must be finite"
    error = _trace_error(lambda x: x.no_such_attribute)
    assert explain_trace_error(error) == str(error)
