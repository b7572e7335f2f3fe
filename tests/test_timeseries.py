"""Diagnosis over time (`scs_jax.timeseries`): every step equals a single-step `diagnose`
with the carried params, and the carried state equals a hand computation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import scs_jax
from scs_jax import Linear, Model, Sensor
from scs_jax.timeseries import Carry, diagnose_series


def _small():
    """x (sensor sx, σ 1) → y = x + b (sensor sy, σ 2): node y holds sy and sx + b."""
    comp = Linear("acc", ("x",), ("y",), [[1.0]], [0.0])
    return Model([comp], [Sensor("sx", "x", 1.0), Sensor("sy", "y", 2.0)]).build()


def _carry(model, c0):
    y = model.node_index("y")
    return Carry(
        init={"c": np.asarray(c0, float), "var": np.zeros(())},
        params=lambda s: {"acc": {"b": s["c"][:, None]}},
        update=lambda s, step: {"c": step.estimate[:, y], "var": step.variance[:, y]},
    )


def test_state_update_equals_hand_computation():
    model = _small()
    rng = np.random.default_rng(0)
    z = rng.normal(size=(5, 4, 2))
    out = diagnose_series(model, z, carry=_carry(model, 0.5), pfa=0.01)
    # Node y's WLS of sy (σ² 4) and sx + c (σ² 1): (sy/4 + sx + c) / 1.25, var 0.8.
    c = np.full(5, 0.5)
    for t in range(4):
        np.testing.assert_allclose(out.state["c"][:, t], c, rtol=1e-12)
        c = (z[:, t, 1] / 4 + z[:, t, 0] + c) / 1.25
    np.testing.assert_allclose(out.final_state["c"], c, rtol=1e-12)
    np.testing.assert_allclose(out.final_state["var"], 0.8, rtol=1e-12)


def test_every_step_equals_single_step_diagnose():
    model = _small()
    rng = np.random.default_rng(1)
    z = rng.normal(size=(40, 3, 2)) * np.array([1.0, 2.0])
    z[:5, :, 1] += 9.0  # sy biased: detected
    z[7, 1, 0] = np.nan  # a missing reading
    carry = _carry(model, rng.normal(size=40) * 0.1)
    out = diagnose_series(model, z, carry=carry, pfa=0.05, keep="all")
    params = jax.jit(carry.params)
    # (the carry absorbs part of the bias into b after step 0: later steps may pass)
    assert out.detected[:5, 0].all() and out.suspects.shape == (40, 3, 3)
    for t in range(3):
        state = jax.tree.map(lambda a, t=t: a[:, t], out.state)
        one = scs_jax.diagnose(model, z[:, t], pfa=0.05, params=params(state))
        np.testing.assert_array_equal(out.detected[:, t], np.asarray(one.detected))
        np.testing.assert_array_equal(out.suspects[:, t], np.asarray(one.suspects))
        np.testing.assert_array_equal(out.nodes.statistic[:, t], np.asarray(one.nodes.statistic))
        np.testing.assert_array_equal(out.nodes.estimate[:, t], np.asarray(one.nodes.estimate))
    # NaN never spreads to other trajectories' state.
    others = np.delete(out.final_state["c"], 7)
    assert np.isfinite(others).all()


def test_without_carry_steps_are_independent_diagnoses():
    model = _small()
    z = np.random.default_rng(2).normal(size=(16, 2, 2)) * 2
    out = diagnose_series(model, z, pfa=0.1, candidates="pairs")
    for t in range(2):
        one = scs_jax.diagnose(model, z[:, t], pfa=0.1, candidates="pairs")
        np.testing.assert_array_equal(out.suspects[:, t], np.asarray(one.suspects))
    assert out.state is None and out.candidate_names == one.candidate_names


def test_step_loop_modes_equal_the_scan():
    model = _small()
    rng = np.random.default_rng(3)
    z = rng.normal(size=(12, 3, 2))
    z[:3, 2, 1] += 8.0
    carry = _carry(model, 0.2)
    scan = diagnose_series(model, z, carry=carry, pfa=0.05)
    loop = diagnose_series(model, z, carry=carry, pfa=0.05, mode=scs_jax.OnePass("vmap"))
    np.testing.assert_array_equal(scan.suspects, loop.suspects)
    np.testing.assert_allclose(scan.final_state["c"], loop.final_state["c"], rtol=1e-12)


def test_global_mode_step_equals_single_step_diagnose():
    model = _small()
    rng = np.random.default_rng(4)
    z = rng.normal(size=(10, 2, 2))
    z[:4, 1, 0] += 7.0
    carry = Carry(
        init={"c": np.zeros(())},
        params=lambda s: {"acc": {"b": s["c"][:, None]}},
        update=lambda s, step: {"c": s["c"] + 0.25},
    )
    out = diagnose_series(model, z, carry=carry, pfa=0.05, mode="global")
    np.testing.assert_allclose(out.state["c"][:, 1], 0.25)
    p = {"acc": {"b": np.full((10, 1), 0.25)}}
    one = scs_jax.diagnose(model, z[:, 1], pfa=0.05, params=p, mode="global")
    np.testing.assert_array_equal(out.suspects[:, 1], np.asarray(one.suspects))
    assert out.node_names == ("model",)


@pytest.mark.slow  # ~30 s of spacecraft compiles; benchmarks/time_series.py checks the same
def test_spacecraft_carry_steps_equal_diagnose():
    from scs_jax.apps.spacecraft import SpacecraftParams, concat, no_fault, sensor_bias, simulate
    from scs_jax.apps.spacecraft.model import reading_columns, spacecraft_model
    from scs_jax.apps.spacecraft.series import integrator_carry

    p = SpacecraftParams()
    model = spacecraft_model(p)
    f = concat(no_fault(24), sensor_bias(24, "accel_x", 9 * 0.00212))
    z = np.asarray(simulate(p, jax.random.key(0), 48, f).readings)[:, reading_columns(model, p)]
    z = z.reshape(24, 2, -1)
    z[3, 1, 25] = np.nan
    carry = integrator_carry(model, p)
    out = diagnose_series(model, z, carry=carry, pfa=1e-3)
    params = jax.jit(carry.params)
    for t in range(2):
        state = jax.tree.map(lambda a, t=t: a[:, t], out.state)
        one = scs_jax.diagnose(model, jnp.asarray(z[:, t]), pfa=1e-3, params=params(state))
        np.testing.assert_array_equal(out.suspects[:, t], np.asarray(one.suspects))
    # HM_Update: r0 ← the position node's WLS, v0 ← v0 + â dt (dt = 1 s).
    full = diagnose_series(model, z[:, :1], carry=carry, pfa=1e-3, keep="all")
    est, var = full.nodes.estimate[:, 0], full.nodes.variance[:, 0]
    r = [model.node_index(f"r{k}") for k in "xyz"]
    a = [model.node_index(f"a{k}") for k in "xyz"]
    np.testing.assert_allclose(out.state["r"][:, 1], est[:, r], rtol=1e-12)
    np.testing.assert_allclose(out.state["v"][:, 1], est[:, a] * 1.0, rtol=1e-12)
    np.testing.assert_allclose(out.state["v_var"][:, 1], var[:, a], rtol=1e-12)


def test_series_bad_input():
    model = _small()
    z = np.zeros((3, 2, 2))
    with pytest.raises(ValueError, match=r"readings must have shape \[trajectories, steps"):
        diagnose_series(model, z[:, 0])
    with pytest.raises(ValueError, match="Carry.params names unknown component 'pump'"):
        bad = Carry({"c": 0.0}, lambda s: {"pump": {"b": s["c"]}}, lambda s, st: s)
        diagnose_series(model, z, carry=bad)
    with pytest.raises(ValueError, match=r"must have shape \(3, 1\)"):
        bad = Carry({"c": 0.0}, lambda s: {"acc": {"b": s["c"]}}, lambda s, st: s)
        diagnose_series(model, z, carry=bad)
    with pytest.raises(ValueError, match="Carry.update must return the state's structure"):
        bad = Carry(
            {"c": 0.0}, lambda s: {"acc": {"b": s["c"][:, None]}}, lambda s, st: {"d": s["c"]}
        )
        diagnose_series(model, z, carry=bad)
    with pytest.raises(ValueError, match=r"inputs must have shape \[trajectories, steps"):
        diagnose_series(model, z, inputs=np.zeros((3, 1, 4)))
    inf = z.copy()
    inf[1, 1, 0] = np.inf
    with pytest.raises(
        ValueError, match=r"readings\[1, 1, 0\] \(sensor 'sx', trajectory 1, step 1\)"
    ):
        diagnose_series(model, inf)
    with pytest.raises(ValueError, match="keep must be"):
        diagnose_series(model, z, keep="some")
    with pytest.raises(ValueError, match="given both as a fixed param and by the carry"):
        diagnose_series(model, z, carry=_carry(model, 0.0), params={"acc": {"b": np.zeros((3, 1))}})


def _sampler(model, steps=12):
    from scs_jax.montecarlo import SeriesTrials

    def sample(keys, index):
        n = keys.shape[0]
        z = np.stack([np.asarray(jax.random.normal(k, (steps, 2))) for k in keys]) * [1.0, 2.0]
        onset = np.where(index % 2 == 0, -1, index % 7)
        t = np.arange(steps)
        z[:, :, 1] += np.where((onset[:, None] >= 0) & (t >= onset[:, None]), 6.0, 0.0)
        faulty = np.zeros((n, model.n_objects), bool)
        faulty[onset >= 0, model.object_names.index("sy")] = True
        return SeriesTrials(z, onset, faulty)

    return sample


def test_run_series_chunks_equal_one_run_and_persistence_metrics(capsys):
    from scs_jax import persistence as ps
    from scs_jax.montecarlo import run_series, series_metrics, trial_keys

    model = _small()
    sample = _sampler(model)
    kw = dict(rules=("per-step", "2-of-3"), deadline=3, pfa=0.02, seed=5)
    whole = series_metrics(run_series(model, sample, 30, chunk_size=64, **kw))
    chunked = series_metrics(run_series(model, sample, 30, chunk_size=8, progress=True, **kw))
    assert whole == chunked
    err = capsys.readouterr().err
    assert "trajectories [" in err and "compiling this model's kernels" in err
    # The same trajectories through diagnose_series and scs_jax.persistence directly.
    trials = sample(trial_keys(5, 30), np.arange(30))
    out = diagnose_series(model, trials.readings, pfa=0.02)
    v = out.window("2-of-3")
    free = ps.nominal_steps(trials.onset, 12)
    fa = ps.false_alarm_rate(v.alarm, free)
    got = whole["2-of-3"]
    assert got["false_alarm"]["rate_per_step"] == fa["rate_per_step"]
    assert got["false_alarm"]["onsets_per_hour"] == fa["onsets_per_hour"]
    assert got["time_to_detect"] == ps.time_to(v.first_detection, trials.onset)
    missed = ps.missed_within(v.alarm, trials.onset, 3)
    assert got["missed_within_deadline"]["p_missed"] == missed["p_missed"]
    truth = np.zeros((30, len(out.candidate_names)), bool)
    truth[:, out.candidate_names.index("sy")] = True
    iso = ps.correct_isolation(v.suspects, truth, trials.onset >= 0)
    assert got["isolation_at_decision"]["correct"] == iso["correct"]
    assert got["isolation_at_decision"]["exact"] == iso["exact"]


def test_run_series_bad_sampler():
    from scs_jax.montecarlo import SeriesTrials, run_series

    model = _small()
    with pytest.raises(TypeError, match="the sampler must return SeriesTrials"):
        run_series(model, lambda k, i: np.zeros((len(i), 3, 2)), 4)
    bad = lambda k, i: SeriesTrials(np.zeros((len(i), 3)), -np.ones(len(i), int), None)  # noqa: E731
    with pytest.raises(ValueError, match=r"readings has shape \(4, 3\)"):
        run_series(model, bad, 4)
    with pytest.raises(ValueError, match="n_trajectories must be >= 0"):
        run_series(model, _sampler(model), -1)
