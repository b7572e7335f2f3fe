"""Bad input to the engine (issue 16): no silent wrong answer, no raw error.

Classes, as in docs/bad_input.md: missing redundancy and port typos (warnings), NaN,
negative variances and overflow inside the kernels (the node rejects), readings and
params (errors before any work), thresholds the dtype cannot hold, and options named in
their errors (σ, tests, params, devices, groups, chunk, the CLI).
"""

import re
import time
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from scs_jax import cli
from scs_jax.consistency import ChiSquare, FixedThreshold, Percent
from scs_jax.diagnosis import check_inputs as _check_inputs
from scs_jax.diagnosis import detect, diagnose, resolve_mode
from scs_jax.examples import adder_gains, adder_gains_readings
from scs_jax.model import Function, Gain, Group, Model, NodeNameWarning, RedundancyWarning, Sensor
from scs_jax.modes import OnePass
from scs_jax.parity import node_wls

METHODS = ["planned", "unrolled", "vmap"]


def _pipe(inlet: str = "flow", **kw):
    """pump: cmd -> flow (x2), pipe: `inlet` -> out (x0.5); a sensor at each node."""
    return Model(
        [Gain("pump", "cmd", "flow", k=2.0), Gain("pipe", inlet, "out", k=0.5)],
        [Sensor("cmd_s", "cmd", 0.1), Sensor("flow_s", "flow", 0.1), Sensor("out_s", "out", 0.1)],
        **kw,
    )


GOOD = np.array([[1.0, 2.0, 1.0]])  # cmd, flow, out: consistent


# ------------------------------------------------ missing redundancy and port typos


def test_port_typo_without_nodes_warns_naming_node_component_and_fix():
    with pytest.warns(NodeNameWarning, match=r"node 'flwo' is read by component 'pipe'") as w:
        _pipe("flwo").build()
    text = str(w[0].message)
    assert "a typo for 'flow'?" in text and "nodes=" in text and "NodeNameWarning" in text
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _pipe("flow").build()  # the right name: silent
        # Declaring the nodes is the fix for a typo and the way to keep an unread node.
        _pipe("flwo", nodes=("cmd", "flow", "flwo", "out")).build()
    with pytest.raises(ValueError, match=r"Component 'pipe' names unknown node 'flwo'"):
        _pipe("flwo", nodes=("cmd", "flow", "out")).build()


def test_port_typo_is_not_claimed_for_a_name_unlike_any_other():
    # An unsensed input nobody writes, with no look-alike node: not a typo (summary()
    # lists it as a node with one value).
    model = Model([Gain("g", "x", "y", k=2.0)], [Sensor("a", "y", 0.1), Sensor("b", "y", 0.1)])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        model.build()


def test_model_without_sensors_warns_that_nothing_can_be_detected():
    model = Model([Gain("pump", "cmd", "flow", k=2.0)]).build()
    with pytest.warns(RedundancyWarning, match=r"no sensors: nothing can ever be detected"):
        d = diagnose(model, np.zeros((2, 0)))
    assert not np.asarray(d.detected).any()


def test_model_without_a_node_of_two_values_warns_in_the_one_pass_mode():
    # One sensor on a chain: every node holds at most one value.
    model = Model(
        [Gain("g1", "u", "m", k=2.0), Gain("g2", "m", "y", k=1.0)], [Sensor("a", "u", 0.1)]
    )
    built = model.build()
    with pytest.warns(
        RedundancyWarning, match=r"no node can hold two values.*node 'm' gets only 'g1: u -> m'"
    ) as w:
        detect(built, np.ones((2, 1)))
    assert "nothing can ever be detected" in str(w[0].message)
    assert "model.summary()" in str(w[0].message)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a second sensor gives node 'm' two values
        fixed = Model(model.components, [*model.sensors, Sensor("b", "m", 0.1)]).build()
        _check_inputs(fixed, np.ones((2, 2)), 0.01, None, OnePass())


# ----------------------------------------- NaN, negative variances and overflow (kernels)


def _log_model():
    """y = log(x): a negative x reading makes the relation NaN at y (two sensors there)."""
    return Model(
        [Function("logger", "x", "y", jnp.log)],
        [Sensor("sx", "x", 0.01), Sensor("sy1", "y", 0.01), Sensor("sy2", "y", 0.01)],
    ).build()


@pytest.mark.parametrize(
    "method, test",
    [(m, ChiSquare(0.01)) for m in METHODS]
    + [("planned", FixedThreshold(0.5))]
    + [("vmap", Percent(5.0))],
    ids=["chi2-planned", "chi2-unrolled", "chi2-vmap", "ft-planned", "percent-vmap"],
)
def test_relation_returning_nan_rejects_its_node(method, test):
    model = _log_model()
    r = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])  # log(1) = 0; log(-1) = NaN
    d = diagnose(model, r, test=test, method=method)
    y = model.node_index("y")
    assert d.detected.tolist() == [False, True]
    assert int(d.nodes.dof[1, y]) == 2  # the NaN value still counts
    assert float(d.nodes.statistic[1, y]) == np.inf
    assert d.suspect_names(1) == ["logger", "sx"]  # removing the NaN value restores it


@pytest.mark.parametrize("method", ["planned", "unrolled"])  # vmap: the same node_wls
def test_callable_q_returning_a_negative_variance_rejects_its_node(method):
    model = Model(
        [Function("f", "x", "y", lambda x: 2 * x, q=lambda x: -1.0 + 0 * x)],
        [Sensor("sx", "x", 0.1), Sensor("sy1", "y", 0.1), Sensor("sy2", "y", 0.1)],
    ).build()
    d = diagnose(model, np.array([[1.0, 2.0, 2.0]]), method=method)
    y = model.node_index("y")
    assert bool(d.nodes.reject[0, y]) and float(d.nodes.statistic[0, y]) == np.inf
    assert d.suspect_names(0) == ["f", "sx"]


def test_node_wls_negative_or_nan_variance_is_infinite_d_with_dof_kept():
    z, valid = jnp.array([1.0, 1.0, 1.0]), jnp.array([True, True, True])
    for bad in (-1.0, jnp.nan):
        fit = node_wls(z, jnp.array([1.0, bad, 1.0]), valid)
        assert float(fit.statistic) == np.inf and int(fit.dof) == 2
    fit = node_wls(z, jnp.array([1.0, -1.0, 1.0]), jnp.array([True, False, True]))
    assert float(fit.statistic) == 0.0  # an invalid slot's variance is never read


@pytest.mark.parametrize("dtype, big", [(np.float64, 1e30), (np.float32, 3e38)])
def test_node_wls_huge_value_gives_inf_or_finite_d_never_nan(dtype, big):
    z = jnp.array([big, 1.0, 1.0, 0.0], dtype)
    s2 = jnp.array([0.01, 0.01, 0.01, 1.0], dtype)
    fit = node_wls(z, s2, jnp.array([True, True, True, False]))  # masked slot: w = 0, z = 0
    assert not np.isnan(float(fit.statistic)) and float(fit.statistic) > 1e6


@pytest.mark.parametrize(
    "method, dtype, big",
    [(m, np.float32, 3e38) for m in METHODS] + [("planned", np.float64, 1e30)],
)
def test_one_huge_reading_rejects_and_other_trials_are_unaffected(method, dtype, big):
    model = adder_gains(0.1)
    r = np.repeat(adder_gains_readings(10.0), 4, 0).astype(dtype)
    r[1, 4] = 0.0  # an adder fault in trial 1
    base = diagnose(model, r, method=method)
    huge = r.copy()
    huge[2, 0] = big  # u reads a huge value in trial 2
    d = diagnose(model, huge, method=method)
    assert bool(d.detected[2]) and "u_sensor" in d.suspect_names(2)
    assert not np.isnan(np.asarray(d.nodes.statistic)[2]).any()
    keep = [0, 1, 3]
    for a, b in zip(base.nodes, d.nodes, strict=True):
        np.testing.assert_array_equal(np.asarray(a)[keep], np.asarray(b)[keep])
    np.testing.assert_array_equal(np.asarray(base.suspects)[keep], np.asarray(d.suspects)[keep])


# ------------------------------------------------------ readings and params (before work)


@pytest.mark.parametrize("value, sign", [(np.inf, "+inf"), (-np.inf, "-inf")])
def test_infinite_reading_is_an_error_naming_sensor_and_trial(value, sign):
    model = adder_gains()
    r = np.repeat(adder_gains_readings(10.0), 3, 0)
    r[1, 4] = value
    where = rf"readings\[1, 4\] \(sensor 's_sensor', trial 1\) is {re.escape(sign)}"
    with pytest.raises(ValueError, match=where):
        diagnose(model, r)
    with pytest.raises(ValueError, match=r"saturated.*NaN for a missing reading"):
        detect(model, r)


def test_float16_readings_are_refused():
    with pytest.raises(ValueError, match=r"readings are float16.*float32 or float64"):
        diagnose(adder_gains(), adder_gains_readings().astype(np.float16))


def test_float64_readings_with_x64_off_warn_how_to_enable_it():
    model = adder_gains()
    with jax.enable_x64(False):
        with pytest.warns(UserWarning, match=r"float64 but JAX's 64-bit mode is off") as w:
            readings, _ = _check_inputs(model, adder_gains_readings(), 0.01, None, OnePass())
        assert readings.dtype == jnp.float32
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # float32 readings: nothing to say
            _check_inputs(model, adder_gains_readings().astype(np.float32), 0.01, None, OnePass())
    assert "jax_enable_x64" in str(w[0].message)


@pytest.mark.parametrize("readings", [[["a"] * 5], np.array([[1 + 1j] * 5]), [[None] * 5]])
def test_readings_that_are_not_numbers_are_a_type_error(readings):
    with pytest.raises(TypeError, match=r"readings must be real numbers"):
        diagnose(adder_gains(), readings)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_params_not_finite_in_some_trial_name_component_field_and_trial(bad):
    model = adder_gains()
    k = np.full(4, 2.0)
    k[[2, 3]] = bad
    with pytest.raises(ValueError, match=r"params\['gain_1'\]\['k'\] is not finite in trial 2 "):
        diagnose(model, np.repeat(adder_gains_readings(), 4, 0), params={"gain_1": {"k": k}})


@pytest.mark.parametrize(
    "params, match",
    [
        ([("gain_1", {"k": [2.0]})], r"params must be a mapping \{component: \{field:"),
        ({"gain_1": [2.0]}, r"params\['gain_1'\] must be a mapping \{field:"),
        ({"gain_1": {"k": ["a"]}}, r"params\['gain_1'\]\['k'\] must be real numbers"),
    ],
)
def test_params_of_the_wrong_kind_are_a_type_error(params, match):
    with pytest.raises(TypeError, match=match):
        diagnose(adder_gains(), adder_gains_readings(), params=params)


# ------------------------------------------------------ thresholds the dtype cannot hold


def test_pfa_with_infinite_or_zero_threshold_at_the_dtype_is_an_error():
    model = adder_gains()
    r = adder_gains_readings().astype(np.float32)
    with jax.enable_x64(False):
        with pytest.raises(ValueError, match=r"pfa=1e-300 .* infinite .*float32.*1\.2e-38"):
            diagnose(model, r, pfa=1e-300)
        with pytest.raises(ValueError, match=r"pfa=0\.999999999 .* zero .*float32.*6\.0e-08"):
            diagnose(model, r, pfa=1 - 1e-9)
    with pytest.raises(ValueError, match=r"pfa=1e-320 .* infinite .*float64"):
        diagnose(model, adder_gains_readings(), pfa=1e-320)
    # In float64 the same P(FA)s are thresholds like any other.
    d = diagnose(model, r, pfa=1e-300)
    assert np.isfinite(np.asarray(d.nodes.threshold)).all()


# --------------------------------------------------------- options named in their errors


def test_sigma_given_as_a_string_is_named():
    with pytest.raises(TypeError, match=r"Sensor 's': sigma must be a number.*got '0.1'"):
        Model([Gain("g", "x", "y", k=2.0)], [Sensor("s", "x", "0.1")]).build()
    with pytest.raises(TypeError, match=r"Sensor 'u_sensor': sigma must be a number"):
        adder_gains().with_sigma(u_sensor="0.1")


@pytest.mark.parametrize(
    "test, match",
    [
        (ChiSquare(np.full(3, 0.01)), r"ChiSquare.* thresholds of shape \(3,\).* 5 tests"),
        (FixedThreshold(np.ones(2)), r"FixedThreshold.* thresholds of shape \(2,\)"),
        (Percent(np.ones((5, 2))), r"Percent.* thresholds of shape \(5, 2\)"),
    ],
)
def test_test_with_the_wrong_number_of_nodes_is_named(test, match):
    with pytest.raises(ValueError, match=match):
        diagnose(adder_gains(), adder_gains_readings(), test=test)


def test_devices_empty_or_not_devices_are_named():
    r = adder_gains_readings()
    with pytest.raises(ValueError, match=r"devices is empty"):
        diagnose(adder_gains(), r, devices=[])
    with pytest.raises(TypeError, match=r"devices must be jax.Device objects.*got 'cpu'"):
        diagnose(adder_gains(), r, devices=["cpu"])


def test_group_members_as_one_string_is_named():
    with pytest.raises(
        TypeError, match=r"Group 'g': members must be a tuple of names.*\('pump',\)"
    ):
        Model([Gain("pump", "a", "b", k=1.0)], [Sensor("s", "a", 0.1)], [Group("g", "pump")])


def test_chunk_zero_is_refused_before_detection(monkeypatch):
    def boom(*a, **k):
        raise AssertionError("detection ran")

    monkeypatch.setattr(OnePass, "detect", boom)
    with pytest.raises(ValueError, match=r"chunk must be a positive number of trials; got 0"):
        diagnose(adder_gains(), adder_gains_readings(), chunk=0)
    with pytest.raises(ValueError, match=r"chunk must be"):
        diagnose(adder_gains(), adder_gains_readings(), chunk=1.5)
    assert isinstance(resolve_mode("one_pass"), OnePass)


@pytest.mark.parametrize(
    "argv, match",
    [
        (["demo", "--pfa", "2"], r"--pfa must lie in \(0, 1\); got 2.0"),
        (["demo", "--trials", "0"], r"--trials must be >= 1; got 0"),
    ],
)
def test_cli_demo_options_are_checked_before_any_work(argv, match, capsys):
    start = time.perf_counter()
    with pytest.raises(SystemExit) as exit_:
        cli.main(argv)
    assert exit_.value.code == 2 and time.perf_counter() - start < 5
    assert re.search(match, capsys.readouterr().err)


def test_demo_function_checks_its_options_before_any_work():
    from scs_jax.apps.spacecraft.demo import demo

    with pytest.raises(ValueError, match=r"pfa must lie in \(0, 1\); got 2"):
        demo(pfa=2)
    with pytest.raises(ValueError, match=r"trials must be an integer >= 1; got 0"):
        demo(trials=0)


def test_chain_of_300_sensed_gains_diagnoses_in_bounded_blocks():
    """Issue 16's memory crash: a chain of 300 sensed gains was killed for memory on its
    first diagnosis. The family kernels run it in blocks bounded by BLOCK_VALUES values."""
    from scs_jax._testing import family_calls

    BLOCK_VALUES, block_size = family_calls.BLOCK_VALUES, family_calls.block_size

    n = 300
    comps = [Gain(f"g{i}", f"x{i - 1}", f"x{i}", 1.0) for i in range(1, n + 1)]
    model = Model(comps, [Sensor(f"s{i}", f"x{i}", 0.1) for i in range(n + 1)]).build()
    z = np.random.default_rng(0).normal(0.0, 0.1, (64, n + 1)).astype(np.float32)
    z[:, 150] += 3.0
    out = diagnose(model, z, pfa=1e-4)
    assert np.asarray(out.detected).all()
    assert np.asarray(out.suspects)[:, model.candidate_names.index("s150")].all()
    assert block_size(model, np.float32, None) * 2 * (n + 1) <= 4 * BLOCK_VALUES
