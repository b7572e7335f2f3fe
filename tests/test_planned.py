"""Planned isolation's build step and the lane-layout kernels.

The exactness argument of the planned isolation (`modes.one_pass._planned`: a pair
{a, b} is its singles' results plus joint work on R_a ∩ R_b and N_a ∩ N_b) rests on one
property of `plan`: the closure of a union is the union of the closures. Checked here on
every pair of objects of random models; the kernels' results against
`scs_jax.reference.one_pass` are in test_reference_equivalence.py.
"""

import itertools

import jax.numpy as jnp
import numpy as np
import pytest
from strategies import random_case

from scs_jax import diagnosis as engine
from scs_jax._testing import kernel_call, lanes, one_pass, planned, validate_params
from scs_jax.consistency import ChiSquare
from scs_jax.examples import adder_gains, adder_gains_readings
from scs_jax.modes import threshold_table
from scs_jax.suspensions import candidate_masks


def _assert_same_stats(got, want):
    """NodeStats equal: decisions, dof and thresholds exactly, the floats to 1e-12."""
    for name, a, b in zip(want._fields, want, got, strict=True):
        if name in ("reject", "dof", "threshold"):
            np.testing.assert_array_equal(np.asarray(b), np.asarray(a), err_msg=name)
        else:
            np.testing.assert_allclose(np.asarray(b), np.asarray(a), 1e-12, 1e-12, err_msg=name)


@pytest.mark.parametrize("topology", range(8))
def test_plan_of_a_pair_is_the_union_of_its_singles(topology):
    model = random_case(topology, 0, batch=1).declared.build()
    n = model.n_objects
    one = [planned.plan(model, np.eye(n, dtype=bool)[i]) for i in range(n)]
    for a, b in itertools.combinations(range(n), 2):
        mask = np.zeros(n, bool)
        mask[[a, b]] = True
        both = planned.plan(model, mask)
        assert set(both.relations) == set(one[a].relations) | set(one[b].relations)
        assert set(both.nodes) == set(one[a].nodes) | set(one[b].nodes)
        assert list(both.relations) == sorted(both.relations)  # schedule order


def test_plan_of_the_adder_example_by_hand():
    # Suspending the adder (Figs. 4–7) removes its three relations (into m, n, s). The
    # gains' reverse relations read m and n, which fall back on the adder's messages
    # when their sensor reading is missing (NaN), so those two can change too, and
    # with them the nodes u and w.
    model = adder_gains()
    mask = np.zeros(model.n_objects, bool)
    mask[model.object_names.index("adder")] = True
    p = planned.plan(model, mask)
    assert {model.relations[k].label for k in p.relations} == {
        "adder: m, n -> s",
        "adder: s, n -> m",
        "adder: s, m -> n",
        "gain_1: m -> u",
        "gain_2: n -> w",
    }
    assert {model.node_names[v] for v in p.nodes} == {"u", "m", "w", "n", "s"}
    # With every reading finite, the sensors at m and n stop that: only the adder's
    # own relations and the nodes they write.
    c = planned.plan(model, mask, complete=True)
    assert {model.relations[k].label.split(":")[0] for k in c.relations} == {"adder"}
    assert {model.node_names[v] for v in c.nodes} == {"m", "n", "s"}


def test_complete_readings_keep_a_sensed_chain_local():
    # Gains in series with a sensor at every node: O(1) changes per candidate when
    # readings are complete, O(n) otherwise (a missing reading lets a change travel).
    from scs_jax.model import Gain, Model, Sensor

    n = 12
    model = Model(
        [Gain(f"g{i}", f"x{i - 1}", f"x{i}", 2.0) for i in range(1, n + 1)],
        [Sensor(f"s{i}", f"x{i}", 0.1) for i in range(n + 1)],
    ).build()
    _, masks = candidate_masks(model, "singles")
    general = planned.schedule(model, masks)
    complete = planned.schedule(model, masks, complete=True)
    # A gain: its two relations and two nodes. A sensor: the relations reading its
    # node (one per neighbouring gain), the nodes they write, and its own node.
    want = 4 * n + sum(1 + 2 * ((i > 0) + (i < n)) for i in range(n + 1))
    assert complete.units == want
    assert general.units > 4 * complete.units
    assert planned.best_schedule(model, masks) == (complete, general)


def test_schedule_composes_pairs_only_when_both_singles_are_candidates():
    model = adder_gains()
    names, masks = candidate_masks(
        model, ["gain_1", "adder", ("gain_1", "adder"), ("gain_1", "s_sensor")]
    )
    s = planned.schedule(model, masks)
    assert len(s.bases) == 3 and len(s.composed) == 1  # gain_1+s_sensor has no s_sensor single
    c = s.composed[0]
    assert (s.bases[c.a].suspended, s.bases[c.b].suspended) == ((0,), (2,))
    assert set(c.relations) == set(s.bases[c.a].relations) & set(s.bases[c.b].relations)
    assert set(c.nodes) == set(s.bases[c.a].nodes) & set(s.bases[c.b].nodes)
    assert sorted(s.rows) == list(range(4))


def test_lane_detection_in_blocks_equals_per_trial_detection():
    # 8192 trials run as two lax.map blocks of 4096 in lanes.detect.
    model = adder_gains(sigma=0.1)
    rng = np.random.default_rng(5)
    r = adder_gains_readings(10.0).repeat(8192, 0) + rng.normal(0, 0.1, (8192, 5))
    r[rng.random(8192) < 0.05, 4] += 1.0
    r[rng.random(8192) < 0.05, 1] = np.nan
    r = jnp.asarray(r)
    test = ChiSquare(jnp.asarray(0.01))
    table = threshold_table(model, test, r.dtype)
    want = one_pass._detect(model, r, {}, test, table)
    got = lanes.detect(model, r, {}, test, table)
    assert 0 < int(np.sum(np.any(want.reject, axis=1))) < 8192
    _assert_same_stats(got, want)


def test_auto_runs_the_planned_family_kernel_and_equals_the_unrolled_and_vmap_ones(monkeypatch):
    model = adder_gains(sigma=0.1)
    calls = []
    real = one_pass._family_isolate
    monkeypatch.setattr(one_pass, "_family_isolate", lambda *a: calls.append(1) or real(*a))
    rng = np.random.default_rng(0)
    r = adder_gains_readings(0.0).repeat(300, 0) + rng.normal(0, 0.1, (300, 5))
    r[rng.random(300) < 0.1, 2] = np.nan  # some trials take the general closures
    a = engine.diagnose(model, r, pfa=0.01, candidates="pairs")
    assert calls and 0 < int(np.sum(a.detected)) and bool(np.any(a.suspects))
    for method in ("unrolled", "vmap"):
        b = engine.diagnose(model, r, pfa=0.01, candidates="pairs", method=method)
        np.testing.assert_array_equal(np.asarray(a.suspects), np.asarray(b.suspects), method)
        np.testing.assert_array_equal(np.asarray(a.nodes.reject), np.asarray(b.nodes.reject))


def test_family_kernels_compile_once_per_model_whatever_the_batch_size():
    model = adder_gains(sigma=0.1)
    rng = np.random.default_rng(2)
    before = kernel_call.cache_size()
    for n in (5, 300, 4097):
        r = adder_gains_readings(0.0).repeat(n, 0) + rng.normal(0, 0.1, (n, 5))
        engine.diagnose(model, r, pfa=0.01)
    # Singles: one kernel detects and isolates (`_kernels.detect_isolate`).
    assert kernel_call.cache_size() - before <= 1


@pytest.mark.parametrize("topology, candidates", [(1, "singles"), (6, "pairs")])
def test_one_kernel_that_detects_and_isolates_equals_the_two_kernels(topology, candidates):
    # `_kernels.detect_isolate` runs the isolation program whose unit 0 is the detection;
    # random models with NaNs (two schedules), per-trial params and per-node P(FA).
    case = random_case(topology, 1, batch=200)
    if case.loop:
        pytest.skip(case.loop)
    model = case.declared.build()
    test = ChiSquare(jnp.asarray(case.pfa))
    r = jnp.asarray(case.readings)
    table = threshold_table(model, test, r.dtype)
    params = validate_params(model, case.params, r.shape[0])
    _, masks = candidate_masks(model, candidates)
    mode, place = one_pass.OnePass(), lambda t: t
    want = mode.detect(model, r, params, test, table, place).tests
    want_ok = mode.isolate(model, r, params, masks, test, table, chunk=None, place=place)
    found, ok = mode.detect_and_isolate(
        model, r, params, masks, test, table, chunk=None, place=place, every=True
    )
    assert np.isnan(case.readings).any() and 0 < int(np.sum(want.reject)) < want.reject.size
    np.testing.assert_array_equal(ok, want_ok)
    _assert_same_stats(found.tests, want)


def test_diagnose_detects_and_isolates_in_one_kernel_without_pairs_only(monkeypatch):
    # Pairs compact (isolating an undetected trial costs many detections); compact=False
    # isolates every trial, so the one kernel serves pairs too. Same diagnoses.
    model = adder_gains(sigma=0.1)
    rng = np.random.default_rng(3)
    r = adder_gains_readings(10.0).repeat(300, 0) + rng.normal(0, 0.1, (300, 5))
    r[rng.random(300) < 0.1, 4] += 1.0
    r[rng.random(300) < 0.1, 2] = np.nan
    calls = []
    real = one_pass._family_detect_isolate
    monkeypatch.setattr(one_pass, "_family_detect_isolate", lambda *a: calls.append(1) or real(*a))
    runs = {}
    for cands, compact in [("singles", True), ("pairs", True), ("pairs", False)]:
        calls.clear()
        runs[cands, compact] = engine.diagnose(
            model, r, pfa=0.01, candidates=cands, compact=compact
        )
        assert bool(calls) == (cands == "singles" or not compact), (cands, compact)
    a, b = runs["pairs", True], runs["pairs", False]
    assert 0 < int(np.sum(a.detected)) < 300 and np.any(a.suspects)
    np.testing.assert_array_equal(np.asarray(a.suspects), np.asarray(b.suspects))
    np.testing.assert_array_equal(np.asarray(a.nodes.reject), np.asarray(b.nodes.reject))
    np.testing.assert_allclose(np.asarray(a.nodes.estimate), np.asarray(b.nodes.estimate), 1e-12)
