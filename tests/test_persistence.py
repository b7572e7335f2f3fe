"""Persistence rules and time metrics (scs_jax.persistence) against plain-loop references
and scipy."""

import json
import math

import numpy as np
import pytest
from scipy import stats

from scs_jax.persistence import (
    Consecutive,
    MofN,
    PerStep,
    correct_isolation,
    false_alarm_rate,
    first_step,
    missed_within,
    nominal_steps,
    rule,
    time_to,
    windowed,
)

RULES = [PerStep(), MofN(1, 1), MofN(1, 4), MofN(2, 3), MofN(3, 5), MofN(5, 5), Consecutive(1)]
RULES += [Consecutive(3), Consecutive(4)]
LENGTHS = [0, 1, 2, 3, 4, 7, 30]


def _m_n(r):
    if isinstance(r, PerStep):
        return 1, 1
    return (r.k, r.k) if isinstance(r, Consecutive) else (r.m, r.n)


def fires_ref(r, seq):
    """Loop over steps: at least m of the last n flags set, steps before 0 unset."""
    m, n = _m_n(r)
    return [sum(seq[s] for s in range(max(0, t - n + 1), t + 1)) >= m for t in range(len(seq))]


def first_ref(seq):
    return next((t for t, f in enumerate(seq) if f), -1)


@pytest.mark.parametrize("r", RULES, ids=lambda r: r.name)
@pytest.mark.parametrize("T", LENGTHS)
def test_rules_match_a_loop_over_steps(r, T):
    rng = np.random.default_rng(T)
    for p in (0.2, 0.5, 0.9):
        flags = rng.random((3, 2, T)) < p
        got = r.apply(flags)
        assert got.shape == flags.shape and got.dtype == np.bool_
        for idx in np.ndindex(3, 2):
            assert got[idx].tolist() == fires_ref(r, flags[idx].tolist())
        m, _ = _m_n(r)
        assert not got[..., : m - 1].any()  # cannot fire before step m-1


def test_consecutive_is_m_of_n_with_m_equal_n():
    flags = np.random.default_rng(1).random((50, 20)) < 0.7
    for k in (1, 2, 3, 6):
        np.testing.assert_array_equal(Consecutive(k).apply(flags), MofN(k, k).apply(flags))


def test_names_lengths_and_parsing():
    assert [PerStep().name, MofN(3, 5).name, Consecutive(3).name] == [
        "per-step",
        "3-of-5",
        "3-consecutive",
    ]
    assert [PerStep().length, MofN(3, 5).length, Consecutive(4).length] == [1, 5, 4]
    assert rule(None) == PerStep() and rule("per-step") == PerStep()
    assert rule("3-of-5") == MofN(3, 5) == rule("3/5")
    assert rule("3-consecutive") == Consecutive(3)
    r = MofN(2, 4)
    assert rule(r) is r and rule(r.name) == r
    assert MofN(np.int64(2), 3) == MofN(2, 3)


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: MofN(4, 3), r"MofN m must be <= n.*m=4, n=3"),
        (lambda: MofN(0, 5), r"MofN m must be an int >= 1; got 0"),
        (lambda: MofN(True, 5), r"MofN m must be an int >= 1; got True"),
        (lambda: MofN(2, 3.0), r"MofN n must be an int >= 1; got 3.0"),
        (lambda: Consecutive(0), r"Consecutive k must be an int >= 1; got 0"),
        (lambda: Consecutive(False), r"Consecutive k must be an int"),
        (lambda: rule("3 of 5"), r"rule must be .*'3-of-5'.*got '3 of 5'"),
        (lambda: rule("5-of-3"), r"MofN m must be <= n"),
        (lambda: rule(3), r"rule must be"),
        (lambda: PerStep().apply(np.ones(4)), r"flags must be a bool array \[\.\.\., T\]"),
        (lambda: MofN(2, 3).apply(np.bool_(True)), r"flags must be a bool array.*shape \(\)"),
    ],
)
def test_bad_rules_and_flags_raise(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_first_step_matches_python():
    rng = np.random.default_rng(2)
    for T in LENGTHS:
        flags = rng.random((4, 5, T)) < 0.15
        got = first_step(flags)
        assert got.shape == (4, 5) and got.dtype == np.int64
        for idx in np.ndindex(4, 5):
            assert got[idx] == first_ref(flags[idx].tolist())


def windowed_ref(detected, suspects, det_rule, iso_rule):
    B, T, C = suspects.shape
    alarm = np.array([fires_ref(det_rule, detected[b].tolist()) for b in range(B)])
    iso = np.zeros((B, T, C), bool)
    for b in range(B):
        for c in range(C):
            iso[b, :, c] = fires_ref(iso_rule, suspects[b, :, c].tolist())
    first_det = [first_ref(alarm[b].tolist()) for b in range(B)]
    first_iso = [next((t for t in range(T) if iso[b, t].any()), -1) for b in range(B)]
    sus = np.array([iso[b, t] if t >= 0 else np.zeros(C, bool) for b, t in enumerate(first_iso)])
    return alarm, first_det, iso, first_iso, sus, iso[:, -1]


@pytest.mark.parametrize(
    "detection, isolation", [(None, None), ("3-of-5", None), ("2/3", "3-consecutive")]
)
@pytest.mark.parametrize("T", [1, 3, 12])
def test_windowed_matches_a_loop_reference(detection, isolation, T):
    rng = np.random.default_rng(T)
    detected = rng.random((40, T)) < 0.6
    suspects = (rng.random((40, T, 4)) < 0.5) & detected[:, :, None]
    got = windowed(detected, suspects, detection, isolation)
    det_rule = rule(detection)
    iso_rule = det_rule if isolation is None else rule(isolation)
    want = windowed_ref(detected, suspects, det_rule, iso_rule)
    for field, w in zip(got._fields, want, strict=True):
        np.testing.assert_array_equal(getattr(got, field), np.asarray(w), err_msg=field)
    assert got.suspects[got.first_isolation >= 0].any(axis=1).all()


@pytest.mark.parametrize(
    "detected, suspects, match",
    [
        (np.ones((2, 3), bool), np.ones((2, 4, 1), bool), r"suspects \[B, T, C\] must match"),
        (np.ones((2, 0), bool), np.ones((2, 0, 1), bool), r"T >= 1"),
        (np.ones((2, 3)), np.ones((2, 3, 1), bool), r"detected must be a bool array \[B, T\]"),
        (np.ones((2, 3), bool), np.ones((2, 3), bool), r"suspects must be a bool array"),
    ],
)
def test_windowed_rejects_bad_shapes(detected, suspects, match):
    with pytest.raises(ValueError, match=match):
        windowed(detected, suspects)


def test_false_alarm_rate_counts_onsets_by_hand():
    alarm = np.array([[0, 1, 1, 0, 1], [1, 1, 0, 0, 0], [1, 0, 0, 1, 1]], bool)
    fault_free = np.array([[1, 1, 1, 1, 1], [0, 1, 1, 1, 1], [1, 1, 1, 0, 0]], bool)
    # Row 0: onsets at 1 and 4. Row 1: step 0 is faulty, step 1 continues it: none.
    # Row 2: onset at 0 (t = 0 firing); step 3 fires from a quiet step but is faulty.
    out = false_alarm_rate(alarm, fault_free, dt_s=1800.0)
    assert (out["n_steps"], out["n_onsets"]) == (12, 3)
    assert out["rate_per_step"] == 5 / 12
    ci = stats.binomtest(5, 12).proportion_ci(confidence_level=0.95, method="exact")
    np.testing.assert_allclose(out["rate_per_step_ci"], [ci.low, ci.high], rtol=1e-12)
    hours = 12 * 1800 / 3600
    assert out["onsets_per_hour"] == pytest.approx(3 / hours, rel=1e-12)
    # Exact Poisson bounds: P(X >= 3; lo) = P(X <= 3; hi) = 2.5 %.
    lo, hi = (c * hours for c in out["onsets_per_hour_ci"])
    assert stats.poisson.sf(2, lo) == pytest.approx(0.025, rel=1e-9)
    assert stats.poisson.cdf(3, hi) == pytest.approx(0.025, rel=1e-9)
    json.dumps(out)


def test_false_alarm_rate_with_no_onsets_and_no_steps():
    out = false_alarm_rate(np.zeros((2, 10), bool), np.ones((2, 10), bool), level=0.9)
    assert out["onsets_per_hour"] == 0 and out["onsets_per_hour_ci"][0] == 0
    assert out["onsets_per_hour_ci"][1] == pytest.approx(-math.log(0.05) * 3600 / 20)
    empty = false_alarm_rate(np.ones((2, 10), bool), np.zeros((2, 10), bool))
    assert empty["n_steps"] == 0 and math.isnan(empty["rate_per_step"])
    assert all(math.isnan(v) for v in empty["rate_per_step_ci"] + empty["onsets_per_hour_ci"])
    assert math.isnan(empty["onsets_per_hour"])


def test_nominal_steps_are_before_the_onset():
    got = nominal_steps(np.array([-1, 0, 2, 5]), 4)
    want = [[1, 1, 1, 1], [0, 0, 0, 0], [1, 1, 0, 0], [1, 1, 1, 1]]
    np.testing.assert_array_equal(got, np.array(want, bool))


def test_time_to_splits_delays_early_and_missed():
    first = np.array([5, -1, 2, 10, 7, -1, 3])
    onset = np.array([3, 4, 4, 10, -1, -1, 0])
    # Delays 2 (b0), 0 (b3), 3 (b6); b1 missed; b2 early; b4, b5 nominal.
    out = time_to(first, onset)
    assert (out["n"], out["n_missed"], out["n_early"]) == (3, 1, 1)
    assert out["mean"] == pytest.approx(5 / 3) and out["median"] == 2
    assert (out["min"], out["max"], out["p90"]) == (0, 3, pytest.approx(2.8))
    d = np.array([2.0, 0.0, 3.0])
    want = stats.t.interval(0.95, 2, loc=d.mean(), scale=stats.sem(d))
    np.testing.assert_allclose(out["mean_ci"], want, rtol=1e-12)
    assert all(math.isnan(v) for v in out["median_ci"])  # 3 values cannot reach 95 %
    json.dumps(out)


@pytest.mark.parametrize("n, ranks", [(10, (2, 9)), (20, (6, 15)), (100, (40, 61))])
def test_median_interval_is_the_tabulated_order_statistics(n, ranks):
    # Values 1..n shuffled: the interval's ends are the ranks themselves.
    delays = np.random.default_rng(n).permutation(n) + 1
    out = time_to(delays, np.zeros(n, np.int64))
    assert out["median_ci"] == list(map(float, ranks))


def test_time_to_with_no_delays_is_nan():
    out = time_to(np.array([-1, 1]), np.array([2, 3]))
    assert (out["n"], out["n_missed"], out["n_early"]) == (0, 1, 1)
    assert all(math.isnan(out[k]) for k in ("mean", "median", "p90", "min", "max"))
    assert all(math.isnan(v) for v in out["mean_ci"] + out["median_ci"])
    one = time_to(np.array([4]), np.array([1]))
    assert one["mean"] == 3 and all(math.isnan(v) for v in one["mean_ci"])


def test_missed_within_inclusive_deadline_and_early_alarms():
    T = 8
    alarm = np.zeros((5, T), bool)
    alarm[0, 5] = True  # onset 2, fires at 2 + 3: found with deadline 3, not 2
    alarm[1, 0] = True  # fires only before its onset 3: missed
    alarm[2, [1, 4]] = True  # early, then at 3 + 1: found
    alarm[4, 0] = True  # nominal: not counted
    onset = np.array([2, 3, 3, 6, -1])  # b3: onset 6, window runs past the record
    assert missed_within(alarm, onset, 3)["n_missed"] == 2  # b1, b3
    out = missed_within(alarm, onset, 2)
    assert (out["n_faulty"], out["n_missed"], out["deadline"]) == (4, 3, 2)
    assert out["p_missed"] == 0.75
    ci = stats.binomtest(3, 4).proportion_ci(confidence_level=0.95, method="exact")
    assert out["p_missed_ci"] == [ci.low, ci.high]
    assert missed_within(alarm, onset, 0)["n_missed"] == 4
    json.dumps(out)


def test_missed_within_three_of_a_hundred_and_none():
    alarm = np.ones((100, 4), bool)
    alarm[:3] = False
    out = missed_within(alarm, np.zeros(100, np.int64), 1, level=0.9)
    ci = stats.binomtest(3, 100).proportion_ci(confidence_level=0.9, method="exact")
    assert (out["p_missed"], out["p_missed_ci"]) == (0.03, [ci.low, ci.high])
    none = missed_within(alarm, np.full(100, -1), 1)
    assert none["n_faulty"] == 0 and math.isnan(none["p_missed"])
    assert all(math.isnan(v) for v in none["p_missed_ci"])


def test_correct_isolation_by_hand():
    suspects = np.array([[1, 1, 0], [0, 1, 0], [0, 0, 1], [0, 0, 0], [1, 0, 0]], bool)
    truth = np.array([[1, 0, 0], [0, 1, 1], [1, 0, 0], [1, 0, 0], [0, 1, 0]], bool)
    faulty = np.array([1, 1, 1, 1, 0], bool)
    # correct: b0, b1; exact: b1 only (b0 has a false extra, b3 is empty); b4 not faulty.
    out = correct_isolation(suspects, truth, faulty)
    assert (out["correct"], out["exact"], out["n_faulty"]) == (0.5, 0.25, 4)
    assert out["mean_suspects"] == 1.0
    ci = stats.binomtest(1, 4).proportion_ci(confidence_level=0.95, method="exact")
    assert out["exact_ci"] == [ci.low, ci.high]
    json.dumps(out)
    empty = correct_isolation(suspects, truth, np.zeros(5, bool))
    assert math.isnan(empty["correct"]) and math.isnan(empty["mean_suspects"])


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: time_to(np.array([1, 2]), np.array([0])), r"first and onset must be"),
        (lambda: time_to(np.array([-2]), np.array([0])), r"-1 or a step"),
        (lambda: time_to(np.array([1.0]), np.array([0])), r"first must be an int array \[B\]"),
        (lambda: time_to(np.array([1]), np.array([0]), level=95), r"level must be .* \(0, 1\)"),
        (lambda: missed_within(np.ones((2, 3), bool), np.array([0, 3]), 1), r"step < T = 3"),
        (
            lambda: missed_within(np.ones((2, 3), bool), np.array([0, 1]), -1),
            r"deadline must be an int >= 0",
        ),
        (lambda: missed_within(np.ones((2, 3), bool), np.array([0, 1]), True), r"deadline"),
        (
            lambda: false_alarm_rate(np.ones((2, 3), bool), np.ones((3, 2), bool)),
            r"fault_free must have alarm's shape \(2, 3\)",
        ),
        (
            lambda: false_alarm_rate(np.ones((2, 3), bool), np.ones((2, 3), bool), dt_s=0),
            r"dt_s must be",
        ),
        (
            lambda: correct_isolation(np.ones((2, 3), bool), np.ones((2, 3), bool), np.ones(3)),
            r"faulty must be a bool array \[B\]",
        ),
        (
            lambda: correct_isolation(
                np.ones((2, 3), bool), np.ones((2, 2), bool), np.ones(2, bool)
            ),
            r"truth must have suspects' shape",
        ),
        (lambda: nominal_steps(np.array([0]), 0), r"n_steps must be an int >= 1"),
    ],
)
def test_bad_metric_inputs_raise(call, match):
    with pytest.raises(ValueError, match=match):
        call()
