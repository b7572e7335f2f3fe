"""The global mode (`scs_jax.modes.GlobalParity`): against the plain NumPy reference
(`scs_jax.reference.global_`), against scipy's χ², against hand-derived cases and the
one-pass mode where theory says they agree, and on bad input."""

import os
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats

import scs_jax as scs
from scs_jax.analysis import linear_suspects
from scs_jax.model import Function, Gain, Model, Relation, Sensor
from scs_jax.modes import GlobalParity
from scs_jax.reference import global_ as reference_global
from scs_jax.suspensions import candidate_masks
from tests.strategies import random_case

LINEAR_TOPOLOGIES = [0, 1, 3, 5, 6, 9, 10, 12]


def _linear(topology):
    case = random_case(topology, batch=8)
    kinds = {c.name.split("_")[1] for c in case.declared.components}
    return case if kinds <= {"gain", "adder", "linear", "join"} else None


def test_random_linear_models_match_the_reference():
    """Statistic, dof and suspects (faults, exact sensors, NaN readings: the fast and the
    general path) equal the reference's, which solves each suspension from scratch by
    the null-space method (SCS_REFERENCE_GLOBAL=N models, default 1; trials with and
    without missing readings)."""
    wanted = int(os.environ.get("SCS_REFERENCE_GLOBAL", "1"))
    compared = 0
    for t in range(60):
        case = _linear(t)
        if case is None:
            continue
        model = case.declared.build()
        try:
            d = scs.diagnose(model, case.readings, pfa=0.01, mode="global", params=case.params)
        except ValueError as e:
            assert "no redundancy" in str(e)
            continue
        nan = np.isnan(case.readings).any(axis=1)
        if not nan.any() or nan.all():
            continue
        pick = np.concatenate([np.flatnonzero(nan)[:1], np.flatnonzero(~nan)[:2]])
        params = {c: {f: v[pick] for f, v in fs.items()} for c, fs in case.params.items()}
        ref = reference_global.diagnose(model, case.readings[pick], pfa=0.01, params=params)
        stat = np.asarray(d.nodes.statistic)[pick, 0]
        finite = np.isfinite(ref.statistic)
        np.testing.assert_array_equal(np.asarray(d.nodes.dof)[pick, 0], ref.dof)
        np.testing.assert_allclose(stat[finite], ref.statistic[finite], rtol=1e-7, atol=1e-9)
        np.testing.assert_array_equal(np.isinf(stat), ~finite)
        np.testing.assert_array_equal(np.asarray(d.detected)[pick], ref.detected)
        np.testing.assert_array_equal(np.asarray(d.suspects)[pick], ref.suspects)
        compared += 1
        if compared == wanted:
            break
    assert compared == (wanted or 1)


def test_spacecraft_matches_the_reference():
    from scs_jax.apps.spacecraft import faults as F
    from scs_jax.apps.spacecraft.model import spacecraft_model
    from scs_jax.apps.spacecraft.params import MIMU_ACCEL_SD, SpacecraftParams
    from scs_jax.apps.spacecraft.simulator import simulate

    p = SpacecraftParams()
    faults = F.concat(F.sensor_bias(1, "accel_x", 12 * MIMU_ACCEL_SD), F.thruster_stuck_off(1, 5))
    z = np.asarray(simulate(p, jax.random.PRNGKey(3), 2, faults, dtype=jnp.float64).readings)
    model = spacecraft_model(p)
    d = scs.diagnose(model, z, pfa=0.003, mode="global")
    ref = reference_global.diagnose(model, z, pfa=0.003)
    np.testing.assert_allclose(np.asarray(d.nodes.statistic)[:, 0], ref.statistic, rtol=1e-8)
    np.testing.assert_array_equal(np.asarray(d.nodes.dof)[:, 0], [17, 17])
    np.testing.assert_array_equal(np.asarray(d.suspects), ref.suspects)
    assert d.suspect_names(1) == ["thruster_5", "cmd_5"]  # the temperature sensor tells
    # float32 gives the same statistics to float32 precision
    d32 = scs.diagnose(model, z.astype(np.float32), pfa=0.003, mode="global")
    np.testing.assert_allclose(np.asarray(d32.nodes.statistic)[:, 0], ref.statistic, rtol=2e-3)


def _islands(ks, sx, sy):
    comps = [Gain(f"g{i}", f"x{i}", f"y{i}", k=k) for i, k in enumerate(ks)]
    sensors = [Sensor(f"sx{i}", f"x{i}", a) for i, a in enumerate(sx)]
    sensors += [Sensor(f"sy{i}", f"y{i}", b) for i, b in enumerate(sy)]
    return Model(comps, sensors).build()


def test_independent_islands_sum_the_one_pass_statistics():
    """Disjoint two-node islands (x_i –gain k_i– y_i, one sensor each): both nodes of an
    island test the same difference, D_x = D_y = (z_y − k z_x)² / (σ_y² + k² σ_x²), and
    the whole model's test sums the islands: D = Σ_i D_i with dof = number of islands."""
    rng = np.random.default_rng(0)
    ks, sx, sy = [2.0, -0.5, 3.0], [0.1, 0.2, 0.05], [0.3, 0.1, 0.2]
    model = _islands(ks, sx, sy)
    x = rng.normal(size=(50, 3))
    z = np.concatenate([x, x * ks], axis=1) + rng.normal(size=(50, 6)) * (sx + sy)
    one = scs.detect(model, z, pfa=0.05)
    glob = scs.detect(model, z, pfa=0.05, mode="global")
    by_hand = (z[:, 3:] - ks * z[:, :3]) ** 2 / (np.square(sy) + np.square(ks) * np.square(sx))
    d_x = np.asarray(one.statistic)[:, [model.node_index(f"x{i}") for i in range(3)]]
    np.testing.assert_allclose(d_x, by_hand, rtol=1e-10)
    np.testing.assert_allclose(np.asarray(glob.statistic)[:, 0], by_hand.sum(1), rtol=1e-10)
    np.testing.assert_array_equal(np.asarray(glob.dof)[:, 0], 3)
    # One island: one test, the same D and dof, so the same verdict at every P(FA).
    single = _islands([2.0], [0.1], [0.3])
    zs = z[:, [0, 3]]
    for pfa in (0.01, 0.2):
        a = scs.detect(single, zs, pfa=pfa)
        b = scs.detect(single, zs, pfa=pfa, mode="global")
        np.testing.assert_array_equal(np.asarray(a.reject)[:, 0], np.asarray(b.reject)[:, 0])


def test_single_node_with_three_sensors_equals_the_node_test():
    model = Model(
        [Gain("g", "x", "y", k=2.0)],
        [Sensor("a", "x", 0.1), Sensor("b", "x", 0.2), Sensor("c", "x", 0.4)],
    ).build()
    rng = np.random.default_rng(1)
    z = 1.0 + rng.normal(size=(40, 3)) * [0.1, 0.2, 0.4]
    z[:5, 1] += 2.0
    one = scs.detect(model, z, pfa=0.01)
    glob = scs.detect(model, z, pfa=0.01, mode="global")
    x = model.node_index("x")
    np.testing.assert_allclose(
        np.asarray(glob.statistic)[:, 0], np.asarray(one.statistic)[:, x], rtol=1e-10
    )
    np.testing.assert_array_equal(np.asarray(glob.dof)[:, 0], np.asarray(one.dof)[:, x])
    np.testing.assert_array_equal(np.asarray(glob.reject)[:, 0], np.asarray(one.reject)[:, x])
    est = scs.diagnose(model, z, pfa=0.01, mode="global").estimate
    np.testing.assert_allclose(np.asarray(est)[:, 1], 2 * np.asarray(est)[:, 0], rtol=1e-12)


def _chain(n=4, sigma=0.1):
    """A sensed chain x0 → x1 → … with loops closed by a second path x0 → x_{n-1}."""
    comps = [Gain(f"g{i}", f"x{i}", f"x{i + 1}", k=1.0 + 0.5 * i) for i in range(n - 1)]
    sensors = [Sensor(f"s{i}", f"x{i}", sigma * (1 + i)) for i in range(n)]
    return Model(comps, sensors).build()


def test_statistic_is_chi_square_under_h0_for_every_mask():
    """Nominal readings: D ~ χ²(dof) with nothing suspended and under each single
    suspension (KS against scipy, 4000 trials, p > 1e-3), dof = rows − rank by hand."""
    model = _chain()
    gains = np.cumprod([1.0, 1.0, 1.5, 2.0])
    rng = np.random.default_rng(2)
    truth = rng.uniform(0.5, 2.0, (4000, 1)) * gains
    z = truth + rng.normal(size=truth.shape) * 0.1 * np.arange(1, 5)
    names, masks = candidate_masks(model, "singles")
    d, dof = GlobalParity().statistics(model, z, np.vstack([np.zeros_like(masks[:1]), masks]))
    d, dof = np.asarray(d), np.asarray(dof)
    # 7 rows (3 exact gains, 4 sensors), 4 unknowns: dof 3; suspending a gain or a
    # sensor removes one redundancy.
    assert dof[0, 0] == 3 and np.all(dof[:, 1:] == 2) and np.all(dof == dof[:1])
    for j in range(d.shape[1]):
        assert scipy.stats.kstest(d[:, j], "chi2", args=(dof[0, j],)).pvalue > 1e-3, names


def test_nan_readings_drop_rows_and_poison_nothing():
    model = _chain()
    rng = np.random.default_rng(3)
    z = np.cumprod([1.0, 1.0, 1.5, 2.0]) * 1.3 + rng.normal(size=(6, 4)) * 0.1
    z[2, 1] = np.nan
    z[4, 3] += 3.0
    both = scs.diagnose(model, z, pfa=0.01, mode="global")
    alone = scs.diagnose(model, np.delete(z, 2, axis=0), pfa=0.01, mode="global")
    keep = [0, 1, 3, 4, 5]
    np.testing.assert_allclose(
        np.asarray(both.nodes.statistic)[keep], np.asarray(alone.nodes.statistic), rtol=1e-10
    )
    np.testing.assert_array_equal(np.asarray(both.suspects)[keep], np.asarray(alone.suspects))
    # The NaN trial is the model without that sensor: dof 2, and the reference agrees.
    ref = reference_global.fit(model, z[2])
    assert int(both.nodes.dof[2, 0]) == ref.dof == 2
    np.testing.assert_allclose(float(both.nodes.statistic[2, 0]), ref.statistic, rtol=1e-8)
    assert np.all(np.isfinite(np.asarray(both.estimate)))


def test_relation_returning_nan_makes_its_row_unavailable_not_consistent():
    model = Model(
        [Function("ln", "x", "y", jnp.log, reverse=[Relation(("y",), "x", jnp.exp)])],
        [Sensor("a", "x", 0.1), Sensor("b", "x", 0.1), Sensor("c", "y", 0.1)],
    ).build()
    z = np.array([[2.0, 2.05, np.log(2.0)], [-1.0, -2.0, 0.3]])
    d = scs.diagnose(model, z, pfa=0.01, mode="global")
    # Trial 1: log(-1.x) is NaN, so the log row drops out; the two x sensors still
    # disagree by 10 σ: detected, with dof 1 (by hand: D = 1² / (0.1² + 0.1²) = 50).
    assert int(d.nodes.dof[1, 0]) == 1
    np.testing.assert_allclose(float(d.nodes.statistic[1, 0]), 50.0, rtol=1e-9)
    assert bool(d.detected[1]) and not bool(d.detected[0])


def test_nonlinear_model_converges_to_the_reference():
    model = Model(
        [Function("sq", "x", "y", lambda x: x**2, q=1e-4)],
        [Sensor("a", "x", 0.05), Sensor("b", "y", 0.1), Sensor("c", "y", 0.2)],
    ).build()
    rng = np.random.default_rng(4)
    x = rng.uniform(1.0, 2.0, 8)
    z = np.stack([x, x**2, x**2], axis=1) + rng.normal(size=(8, 3)) * [0.05, 0.1, 0.2]
    z[0, 1] += 1.5
    mode = GlobalParity(iterations=8)
    d = scs.detect(model, z, mode=mode)
    ref = [reference_global.fit(model, zz, x0=np.array([zz[0], zz[0] ** 2])) for zz in z]
    np.testing.assert_allclose(np.asarray(d.statistic)[:, 0], [f.statistic for f in ref], rtol=1e-6)


def test_no_redundancy_is_a_clear_error_naming_the_unobservable_nodes():
    model = Model([Gain("g", "x", "y", k=2.0)], [Sensor("a", "x", 0.1)]).build()
    with pytest.raises(ValueError, match=r"no redundancy \(2 rows, rank 2\)"):
        scs.diagnose(model, np.ones((3, 1)), mode="global")
    model = Model(
        [Gain("g", "x", "y", k=2.0), scs.Adder("add", ("y", "w"), "v")], [Sensor("a", "x", 0.1)]
    ).build()
    with pytest.raises(ValueError, match=r"Unobservable nodes: \['w', 'v'\]"):
        scs.diagnose(model, np.ones((3, 1)), mode="global")


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"test": scs.FixedThreshold(1.0)}, "chi-square test of the whole model"),
        ({"pfa": {"x0": 0.01}}, "give a scalar pfa"),
        ({"pfa": [0.01, 0.02]}, r"pfa must be a scalar or 1 value"),
        ({"method": "planned"}, "selects a one-pass kernel"),
        ({"mode": "glob"}, "mode must be 'one_pass', 'global'"),
    ],
)
def test_bad_options_are_named(kwargs, match):
    kwargs = {"mode": "global", **kwargs}
    with pytest.raises(ValueError, match=match):
        scs.diagnose(_chain(), np.ones((2, 4)), **kwargs)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"solver": "resolve"}, "solver must be 'auto' or 'per_trial'"),
        ({"deletion": 1}, "deletion must be True or False"),
        ({"iterations": 0}, "iterations must be an int >= 1"),
    ],
)
def test_bad_mode_fields_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        GlobalParity(**kwargs)


def test_spacecraft_noise_free_faults_reach_the_linear_limit():
    """Every single fault of the spacecraft at vanishing noise (Fig. 16 and Fig. 17
    models): the global mode's suspects equal the linear-algebraic limit, case by case
    (RESULTS.md lists them beside the one-pass sets)."""
    from scs_jax._testing import noise_free
    from scs_jax.apps.spacecraft import faults as F
    from scs_jax.apps.spacecraft.model import reading_columns, spacecraft_model
    from scs_jax.apps.spacecraft.simulator import simulate
    from scs_jax.studies.noise_free import noise_free_params

    _fault_cases = noise_free._fault_cases

    params = noise_free_params(1e-6)
    cases = _fault_cases()
    faults = F.concat(*(c[2] for c in cases))
    sim = simulate(
        noise_free_params(1e-12),
        jax.random.PRNGKey(0),
        faults.n_trials,
        faults,
        dtype=jnp.float64,
    )
    for temps in (True, False):
        model = spacecraft_model(params, temperature_sensors=temps)
        z = np.asarray(sim.readings)[:, reading_columns(model, params)]
        d = scs.diagnose(model, z, pfa=1e-6, mode="global")
        names, limit = linear_suspects(model, z)
        detected = np.asarray(d.detected)
        np.testing.assert_array_equal(np.asarray(d.suspects)[detected], limit[detected])
        if not temps:  # Fig. 17: thruster 5 stuck off suspects 12 objects (one-pass: 16)
            row = [c[0] for c in cases].index("thruster_5 stuck off")
            assert d.suspect_names(row) == [
                *(f"thruster_{i}" for i in range(4, 12)),
                "cmd_5",
                "cmd_6",
                "cmd_8",
                "cmd_11",
            ]


def test_tuning_in_the_global_mode_tunes_one_pfa():
    """trial_stats(consistency_mode="global") keeps the whole model's statistic (one
    column, dof up to rows − rank), tune returns one P(FA), and evaluate scores it with
    the global mode's diagnose."""
    from scs_jax import tuning as tu
    from scs_jax.montecarlo import Trials

    model = _chain()
    gains = np.cumprod([1.0, 1.0, 1.5, 2.0])
    sd = 0.1 * np.arange(1, 5)

    def sample(keys, index):
        rng = np.random.default_rng(int(index[0]))
        z = rng.uniform(0.5, 2.0, (index.size, 1)) * gains + rng.normal(size=(index.size, 4)) * sd
        fault = index % 2 == 1
        z[fault, 2] += 3.0  # 10 σ of s2
        faulty = np.zeros((index.size, model.n_objects), bool)
        faulty[fault, model.object_names.index("s2")] = True
        return Trials(z, faulty)

    modes = np.where(np.arange(400) % 2 == 1, 0, -1)
    stats = tu.trial_stats(model, sample, modes, seed=0, chunk_size=200, consistency_mode="global")
    assert stats.statistic.shape == (400, 1) and set(np.asarray(stats.dof)[:, 0]) == {3}
    direct = scs.detect(model, sample(None, np.arange(200)).readings, mode="global")
    np.testing.assert_allclose(stats.statistic[:200, 0], direct.statistic[:, 0], rtol=1e-12)
    res = tu.tune(stats, [1.0], steps=20)
    assert res.values.shape == (1,) and 0 < float(res.values[0]) < 1
    ev = tu.evaluate(
        model,
        sample,
        modes,
        test=res.test,
        weights=[1.0],
        seed=1,
        chunk_size=200,
        consistency_mode="global",
    )
    # The bias is 10 σ of s2: detected in nearly every faulty trial, and isolated with
    # s2 among the suspects; the nominal trials alarm near the tuned P(FA).
    z = np.concatenate([sample(None, np.arange(k, k + 200)).readings for k in (0, 200)])
    np.testing.assert_array_equal(
        ev.detected, scs.diagnose(model, z, test=res.test, mode="global").detected
    )
    assert ev.metrics["pmd"][0] < 0.05 and ev.metrics["correct_isolation_detected"][0] > 0.95


def test_per_trial_solver_equals_the_shared_factorization():
    """The general path (every trial and suspension solved on its own, masks as row
    weights) and the fast path (one factorization, the deletion formula) agree."""
    model = _chain()
    rng = np.random.default_rng(5)
    z = np.cumprod([1.0, 1.0, 1.5, 2.0]) * 1.2 + rng.normal(size=(16, 4)) * 0.1 * np.arange(1, 5)
    z[::3, 1] += 1.5
    a = scs.diagnose(model, z, pfa=0.05, mode=GlobalParity())
    b = scs.diagnose(model, z, pfa=0.05, mode=GlobalParity(solver="per_trial"))
    np.testing.assert_allclose(
        np.asarray(a.nodes.statistic), np.asarray(b.nodes.statistic), rtol=1e-9
    )
    np.testing.assert_array_equal(np.asarray(a.suspects), np.asarray(b.suspects))
    np.testing.assert_allclose(np.asarray(a.estimate), np.asarray(b.estimate), rtol=1e-9)
    np.testing.assert_allclose(np.asarray(a.residual), np.asarray(b.residual), atol=1e-9)


def test_global_mode_takes_a_chunk():
    """diagnose(mode="global", chunk=N) blocks the isolation (it raised TypeError: the
    chunk is a static field of the mode)."""
    m = Model(
        [Gain("g", "u", "y", k=2.0)], [Sensor("su", "u", 0.1), Sensor("sy", "y", 0.1)]
    ).build()
    z = np.random.default_rng(0).normal(0, 0.1, (50, 2))
    z[:5, 1] += 3
    a = scs.diagnose(m, z, mode="global", chunk=16)
    b = scs.diagnose(m, z, mode="global")
    np.testing.assert_array_equal(np.asarray(a.suspects), np.asarray(b.suspects))
    assert int(a.detected.sum()) >= 5


def test_deletion_formula_equals_resolving_every_suspension():
    """Off the shared path (nonlinear relations, loops, exact sensors, missing readings),
    each trial is factored once and every suspension follows by the deletion formula
    (`solver="per_trial"`); it equals re-solving each suspension at the same
    linearization (`deletion=False`): dof exactly, D to rounding, on every single and
    pair suspension of random models with missing readings: by default a nonlinear loop;
    SCS_DELETION=N for the first N (8 pass, with nonlinear models and exact sensors)."""
    wanted = int(os.environ.get("SCS_DELETION", "0"))
    compared = 0
    for t in range(40) if wanted else (2,):
        case = random_case(t, batch=8)
        model = case.declared.build()
        if not np.isnan(case.readings).any():
            continue
        _, masks = candidate_masks(model, "pairs")
        try:
            got = GlobalParity(solver="per_trial").statistics(
                model, case.readings, masks, params=case.params
            )
        except ValueError as e:
            assert "no redundancy" in str(e)
            continue
        want = GlobalParity(solver="per_trial", deletion=False).statistics(
            model, case.readings, masks, params=case.params
        )
        (d, dof), (d_ref, dof_ref) = (tuple(map(np.asarray, x)) for x in (got, want))
        np.testing.assert_array_equal(dof, dof_ref)
        np.testing.assert_array_equal(np.isinf(d), np.isinf(d_ref))
        finite = np.isfinite(d_ref)
        np.testing.assert_allclose(d[finite], d_ref[finite], rtol=1e-7, atol=1e-9)
        compared += 1
        if compared == wanted:
            break
    assert compared == (wanted or 1)


def test_a_missing_reading_on_the_shared_path_is_the_model_without_that_sensor():
    """A NaN reading is a row without weight in the shared factorization (no path
    switch): the trial's statistic, dof, estimate and suspects are those of the model
    built without that sensor, given the other readings; and such trials do not leave
    the shared path (the spacecraft: constant Jacobian, variances that depend on x)."""
    from scs_jax.apps.spacecraft import faults as F
    from scs_jax.apps.spacecraft.model import spacecraft_model
    from scs_jax.apps.spacecraft.params import SpacecraftParams
    from scs_jax.apps.spacecraft.simulator import simulate
    from scs_jax.model import groups_of, sensors_of

    p = SpacecraftParams()
    faults = F.concat(F.no_fault(4), F.sensor_bias(4, "accel_x", 0.02))
    z = np.array(simulate(p, jax.random.PRNGKey(3), 8, faults, dtype=jnp.float64).readings)
    model = spacecraft_model(p)
    for name in ("cmd_1",):  # a command: its thrusters' variances follow the estimate
        j = model.sensor_names.index(name)
        missing = z.copy()
        missing[:, j] = np.nan
        table = jnp.full((64, 1), 1e9)
        run = GlobalParity()._run
        _, carry = run(model, jnp.asarray(missing), {}, None, table, lambda t: t)
        assert carry.fast.all()  # every trial stayed on the shared path
        got = scs.diagnose(model, missing, pfa=0.01, mode="global")
        sensors = [s for s in sensors_of(model) if s.name != name]
        groups = [g for g in groups_of(model) if name not in g.members]
        with warnings.catch_warnings():  # the model without it warns of what it lacks
            warnings.simplefilter("ignore")
            alone = Model(list(model.components), sensors, groups).build()
        want = scs.diagnose(alone, np.delete(z, j, axis=1), pfa=0.01, mode="global")
        np.testing.assert_array_equal(got.nodes.dof, want.nodes.dof)
        np.testing.assert_allclose(got.nodes.statistic, want.nodes.statistic, rtol=1e-4)
        np.testing.assert_allclose(got.estimate, want.estimate, rtol=1e-4, atol=1e-6)
        shared = [got.candidate_names.index(c) for c in want.candidate_names]
        np.testing.assert_array_equal(np.asarray(got.suspects)[:, shared], want.suspects)
        assert not np.asarray(got.suspects)[:, got.candidate_names.index(name)].any()


def test_missing_readings_and_trials_with_their_own_variances_match_the_general_path(
    monkeypatch,
):
    """Trials missing readings (one or two, at random sensors) stay on the shared basis:
    their missing rows removed in the kernel, and the trials whose variances no other
    trial shares (a missing command leaves its thrusters' variances to the estimate)
    factored in the kernel. Statistic, dof, estimate, residuals and every suspension's
    statistic equal the general path's (each trial solved on its own, by SVD)."""
    from scs_jax._testing import global_shared
    from scs_jax.apps.spacecraft import faults as F
    from scs_jax.apps.spacecraft.model import spacecraft_model
    from scs_jax.apps.spacecraft.params import SpacecraftParams
    from scs_jax.apps.spacecraft.simulator import simulate
    from scs_jax.suspensions import candidate_masks

    p = SpacecraftParams()
    faults = F.concat(F.no_fault(16), F.sensor_bias(16, "accel_x", 0.02))
    z = np.array(simulate(p, jax.random.PRNGKey(7), 32, faults, dtype=jnp.float64).readings)
    model = spacecraft_model(p)
    rng = np.random.default_rng(2)
    cmds = [j for j, n in enumerate(model.sensor_names) if n.startswith("cmd")]
    z[np.arange(0, 32, 2), rng.choice(cmds, 16)] = np.nan  # half the trials miss a command
    z[np.arange(1, 32, 4), rng.integers(0, z.shape[1], 8)] = np.nan
    z[np.arange(1, 32, 8), rng.integers(0, z.shape[1], 4)] = np.nan  # some miss two
    calls = []
    own = global_shared._apply_own
    monkeypatch.setattr(
        global_shared, "_apply_own", lambda *a, **k: calls.append(a[1].shape) or own(*a, **k)
    )
    masks = candidate_masks(model)[1]
    shared, general = GlobalParity(), GlobalParity(solver="per_trial")
    a = scs.diagnose(model, z, pfa=0.01, mode=shared)
    assert calls  # some trials were factored in the kernel
    b = scs.diagnose(model, z, pfa=0.01, mode=general)
    np.testing.assert_array_equal(np.asarray(a.nodes.dof), np.asarray(b.nodes.dof))
    # Variances that depend on x settle to 1e-5 (shared path) or over the Gauss–Newton
    # steps (general path): statistics agree to about that.
    np.testing.assert_allclose(a.nodes.statistic, b.nodes.statistic, rtol=1e-4)
    np.testing.assert_allclose(a.estimate, b.estimate, rtol=1e-4, atol=1e-7)
    np.testing.assert_allclose(a.residual, b.residual, rtol=1e-3, atol=1e-5)
    np.testing.assert_array_equal(np.asarray(a.suspects), np.asarray(b.suspects))
    d_a, dof_a = shared.statistics(model, z, masks)
    d_b, dof_b = general.statistics(model, z, masks)
    np.testing.assert_array_equal(dof_a, dof_b)
    np.testing.assert_allclose(d_a, d_b, rtol=1e-4, atol=1e-8)


def test_eliminating_exact_intermediate_nodes_changes_no_number():
    """GlobalParity(eliminate=True) solves the nodes written by one exact relation
    instead of fitting them (a chain of two, one read by a second relation): the same
    statistic, dof, estimate, residuals and every suspension's (D, dof) as the whole
    system, on a nonlinear model with a missing reading."""
    from scs_jax.model import Function

    comps = [
        Function("sq", "u", "y", lambda u: u**2),  # exact: y is eliminated
        Function("sn", "y", "w", lambda y: jnp.sin(y) + y),  # exact, reads y
        Function("gain", "u", "v", lambda u: 3.0 * u, q=0.01),  # noisy: v stays
    ]
    sensors = [
        Sensor("su1", "u", 0.05),
        Sensor("su2", "u", 0.05),
        Sensor("sy", "y", 0.1),
        Sensor("sw", "w", 0.1),
        Sensor("sv", "v", 0.2),
    ]
    model = Model(comps, sensors).build()
    from scs_jax._testing import global_reduced
    from scs_jax.modes.global_ import system

    sys = system(model)
    s_ref = np.array([0.0, 0.0, 0.01] + [1.0] * len(sensors))
    elim = global_reduced.elimination(sys.constraints, sys.n_rows, model.n_nodes, s_ref)
    assert [model.node_names[t] for t in elim.targets] == ["y", "w"]
    rng = np.random.default_rng(4)
    u = 1.0 + 0.2 * rng.standard_normal(6)
    z = np.stack([u, u, u**2, np.sin(u**2) + u**2, 3 * u], axis=1)
    z = z + rng.standard_normal(z.shape) * np.array([0.05, 0.05, 0.1, 0.1, 0.2])
    z[1, 2] += 1.0  # a fault on sy
    z[2, 3] = np.nan  # a missing reading
    from scs_jax.suspensions import candidate_masks

    masks = candidate_masks(model, "pairs")[1]
    whole, reduced = GlobalParity(iterations=8), GlobalParity(iterations=8, eliminate=True)
    a = scs.diagnose(model, z, pfa=0.05, mode=whole)
    b = scs.diagnose(model, z, pfa=0.05, mode=reduced)
    np.testing.assert_array_equal(np.asarray(a.nodes.dof), np.asarray(b.nodes.dof))
    np.testing.assert_allclose(a.nodes.statistic, b.nodes.statistic, rtol=1e-9)
    np.testing.assert_allclose(a.estimate, b.estimate, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(a.residual, b.residual, rtol=1e-7, atol=1e-9)
    np.testing.assert_array_equal(np.asarray(a.suspects), np.asarray(b.suspects))
    d_a, dof_a = whole.statistics(model, z, masks)
    d_b, dof_b = reduced.statistics(model, z, masks)
    np.testing.assert_array_equal(dof_a, dof_b)
    np.testing.assert_allclose(d_a, d_b, rtol=1e-8, atol=1e-10)
