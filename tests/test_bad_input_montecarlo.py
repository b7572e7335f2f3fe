"""Bad input to the Monte Carlo driver, sweeps and tuning (issue #16): every bad option
raises TypeError / ValueError naming it, before any trial is sampled; a sampler's bad
output is named before it is diagnosed; NaN statistics never pass for misses."""

import math
import tempfile
from pathlib import Path

import hypothesis.strategies as st
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings

from scs_jax import tuning as tu
from scs_jax.consistency import ChiSquare
from scs_jax.examples.adder_gains import adder_gains
from scs_jax.montecarlo import Tally, Trials, run, sweep

MODEL = adder_gains()
TRUTH = np.array([1.0, 2.0, 16.0, 8.0, 10.0])  # u, m, w, n, s
N_OBJECTS = 8  # 3 components, 5 sensors


def _readings(index):
    noise = np.stack([np.random.default_rng(int(i)).standard_normal(5) for i in index])
    return TRUTH + 0.01 * noise


def sampler(keys, index):
    return Trials(_readings(index), np.zeros((len(index), N_OBJECTS), bool))


class Counting:
    """A sampler that counts its calls and returns what `make(index)` makes."""

    def __init__(self, make=None):
        self.calls = 0
        self.make = make or (lambda index: sampler(None, index))

    def __call__(self, keys, index):
        self.calls += 1
        return self.make(index)


@pytest.mark.parametrize(
    ("options", "error", "match"),
    [
        ({"n_trials": 100.5}, TypeError, r"n_trials must be an integer; got 100\.5 \(float\)"),
        ({"n_trials": 8.0}, TypeError, r"n_trials must be an integer"),
        ({"n_trials": -1}, ValueError, r"n_trials must be >= 0; got -1"),
        ({"n_trials": True}, TypeError, r"n_trials must be an integer; got True \(bool\)"),
        ({"n_trials": "8"}, TypeError, r"n_trials must be an integer"),
        ({"chunk_size": 0}, ValueError, r"chunk_size must be >= 1; got 0"),
        ({"chunk_size": 2.5}, TypeError, r"chunk_size must be an integer"),
        ({"chunk_size": np.bool_(True)}, TypeError, r"chunk_size must be an integer"),
        ({"chunk_size": None}, TypeError, r"chunk_size must be an integer"),
        ({"seed": 1.5}, TypeError, r"seed must be an integer"),
        ({"seed": 2**64}, ValueError, r"seed must lie in \[-2\*\*63, 2\*\*63\)"),
        ({"progress": "yes"}, TypeError, r"progress must be True or False"),
        ({"candidates": 5}, TypeError, r"candidates must be 'singles', 'pairs', or a list"),
        ({"candidates": [3]}, TypeError, r"candidates must be"),
        ({"candidates": [()]}, TypeError, r"candidates must be"),
        ({"pfaa": 0.01}, TypeError, r"run got unknown option\(s\) \['pfaa'\]"),
        ({"readings": np.zeros((2, 5))}, TypeError, r"unknown option\(s\) \['readings'\]"),
    ],
)
def test_bad_run_options_name_the_option_before_any_work(options, error, match):
    sample = Counting()
    kwargs = {"n_trials": 8, "pfa": 0.01, **options}
    with pytest.raises(error, match=match):
        run(MODEL, sample, kwargs.pop("n_trials"), **kwargs)
    assert sample.calls == 0


def test_bad_model_and_sampler_are_named():
    with pytest.raises(TypeError, match=r"model must be a built model \(Model\.build\(\)\)"):
        run("adder", sampler, 8)
    with pytest.raises(TypeError, match=r"sampler must be callable"):
        run(MODEL, None, 8)


def test_numpy_integer_options_are_accepted():
    ref = run(MODEL, sampler, 8, seed=1, chunk_size=4, pfa=0.01)
    got = run(MODEL, sampler, np.int64(8), seed=np.int32(1), chunk_size=np.uint8(4), pfa=0.01)
    assert got == ref and isinstance(got.nominal, int)
    assert ref.nominal == 8
    assert run(MODEL, sampler, 0, pfa=0.01) == Tally()


@pytest.mark.parametrize(
    ("make", "error", "match"),
    [
        (
            lambda index: Trials(_readings(index), np.zeros((len(index), 5), bool)),
            ValueError,
            r"sampler's Trials\.faulty has shape \(4, 5\); expected \(4, 8\)",
        ),
        (
            lambda index: Trials(_readings(index)[:, :4], np.zeros((len(index), 8), bool)),
            ValueError,
            r"sampler's Trials\.readings has shape \(4, 4\); expected \(4, 5\)",
        ),
        (
            lambda index: Trials(_readings(index)[:2], np.zeros((2, 8), bool)),
            ValueError,
            r"Trials\.readings has shape \(2, 5\); expected \(4, 5\): one row per key",
        ),
        (
            lambda index: Trials(_readings(index)[0], np.zeros((len(index), 8), bool)),
            ValueError,
            r"Trials\.readings has shape \(5,\)",
        ),
        (
            lambda index: Trials(np.ones((len(index), 5), int), np.zeros((len(index), 8), bool)),
            TypeError,
            r"Trials\.readings must be floating point .* got int64",
        ),
        (
            lambda index: Trials(_readings(index), np.full((len(index), 8), 2)),
            ValueError,
            r"Trials\.faulty must be booleans \(or 0/1\)",
        ),
        (
            lambda index: (_readings(index), np.zeros((len(index), 8), bool)),
            TypeError,
            r"sampler must return Trials\(readings, faulty, params\); got tuple",
        ),
    ],
)
def test_bad_sampler_output_is_named_before_diagnosis(make, error, match):
    with pytest.raises(error, match=match):
        run(MODEL, Counting(make), 8, chunk_size=4, pfa=0.01)


def test_zero_one_faulty_integers_are_accepted():
    def ints(keys, index):
        t = sampler(keys, index)
        return t._replace(faulty=t.faulty.astype(np.int8))

    assert run(MODEL, ints, 8, chunk_size=4, pfa=0.01) == run(
        MODEL, sampler, 8, chunk_size=4, pfa=0.01
    )


# ----------------------------------------------------------------------------- tuning


def test_tuning_checks_chunk_size_seed_and_sampler():
    mode = np.array([-1] * 4 + [0] * 4)
    for chunk_size, error, match in [
        (0, ValueError, r"chunk_size must be >= 1; got 0"),
        (2.0, TypeError, r"chunk_size must be an integer"),
    ]:
        with pytest.raises(error, match=match):
            tu.trial_stats(MODEL, sampler, mode, seed=0, chunk_size=chunk_size)
        with pytest.raises(error, match=match):
            tu.evaluate(
                MODEL, sampler, mode, test=ChiSquare(0.01), weights=[1.0], seed=0,
                chunk_size=chunk_size,
            )  # fmt: skip
    with pytest.raises(TypeError, match=r"seed must be an integer"):
        tu.trial_stats(MODEL, sampler, mode, seed=None)
    with pytest.raises(ValueError, match=r"mode must be a non-empty 1-D integer array"):
        tu.trial_stats(MODEL, sampler, np.array([], int), seed=0)
    narrow = Counting(lambda index: Trials(_readings(index), np.zeros((len(index), 3), bool)))
    with pytest.raises(ValueError, match=r"sampler's Trials\.faulty has shape \(8, 3\)"):
        tu.trial_stats(MODEL, narrow, mode, seed=0)


def test_trial_stats_overflow_is_an_infinite_statistic_never_nan():
    mode = np.array([-1] * 4 + [0] * 4)

    def overflowing(keys, index):
        t = sampler(keys, index)
        r = t.readings.copy()
        r[index == 5, 0] = 1e308  # u reads 1e308: inf - inf in the WLS, D is NaN at m
        return t._replace(readings=r)

    # The overflow makes D infinite (the node rejects, issue 16), never NaN, so the
    # tuner's NaN check has nothing to refuse: trial 5 counts as a rejection at m.
    stats = tu.trial_stats(MODEL, overflowing, mode, seed=0)
    stat = np.asarray(stats.statistic)
    m = MODEL.node_index("m")
    assert np.isinf(stat[5, m]) and not np.isnan(stat).any()
    assert np.isfinite(np.delete(stat, 5, axis=0)).all()


def test_hand_made_trial_stats_nan_never_rejects():
    """Documented behaviour: in a TrialStats built by hand, a NaN statistic at a tested
    node never rejects (as in the engine), so in a faulty trial it counts as a miss."""
    stat = jnp.array([[0.1], [np.nan], [50.0]])
    dof = jnp.ones((3, 1), jnp.int32)
    stats = tu.TrialStats(stat, dof, jnp.array([-1, 0, 0], jnp.int32), 1)
    r = tu.rates(jnp.array([math.log(0.01 / 0.99)]), stats, [1.0])
    assert float(r.pfa) == 0.0 and float(r.pmd) == 0.5


# ------------------------------------------------------------------------------ fuzz

_BAD_INTS = st.one_of(
    st.floats(allow_nan=True),
    st.booleans(),
    st.none(),
    st.text(max_size=3),
    st.integers(-(2**70), -1),
)


def _is_count(v, minimum):
    return isinstance(v, int | np.integer) and not isinstance(v, bool) and v >= minimum


@settings(max_examples=60, deadline=None)
@given(
    n_trials=st.one_of(st.sampled_from([0, 4, 8, np.int64(8)]), _BAD_INTS),
    chunk_size=st.one_of(st.sampled_from([4, 8, np.int16(4)]), _BAD_INTS),
    seed=st.one_of(st.integers(-(2**63), 2**63 - 1), st.integers(2**63, 2**80), _BAD_INTS),
    progress=st.one_of(st.just(False), st.integers(0, 1), st.text(max_size=2)),
    candidates=st.sampled_from(
        ["singles", ["adder"], [("adder", "s_sensor")], "single", 5, None, [], [3], ["nope"]]
    ),
)
def test_fuzz_run_options(n_trials, chunk_size, seed, progress, candidates):
    bad = set()
    if not _is_count(n_trials, 0):
        bad.add("n_trials")
    if not _is_count(chunk_size, 1):
        bad.add("chunk_size")
    if not (_is_count(seed, -(2**63)) and seed < 2**63):
        bad.add("seed")
    if not isinstance(progress, bool):
        bad.add("progress")
    if candidates not in ("singles", ["adder"], [("adder", "s_sensor")]):
        bad.add("candidate")
    try:
        out = run(
            MODEL, sampler, n_trials, seed=seed, chunk_size=chunk_size, progress=progress,
            candidates=candidates, pfa=0.01,
        )  # fmt: skip
    except (TypeError, ValueError) as e:
        assert bad, e
        assert any(name in str(e) for name in bad), e
    else:
        assert not bad and isinstance(out, Tally)
        assert out.nominal == n_trials


_VALUES = (
    st.one_of(st.integers(), st.floats(), st.booleans(), st.none(), st.text(max_size=3))
    | st.builds(np.int64, st.integers(-5, 5))
    | st.builds(np.float32, st.floats(-1, 1, width=32))
)


@settings(max_examples=80, deadline=None)
@given(
    points=st.one_of(
        st.lists(st.dictionaries(st.text(max_size=2), _VALUES, max_size=2), max_size=3),
        st.lists(st.sampled_from([1, "a", None, {1: 2}, {"s": {1}}, {"c": 1j}]), min_size=1),
        st.sampled_from([None, 5, "ab", {"a": 1}]),
    ),
    evaluate=st.sampled_from(
        [lambda p: {"v": 1}, lambda p: {"a": np.arange(2)}, None, 3, lambda p: {"s": {1}}]
    ),
    path=st.sampled_from([None, "file", 3, b"x"]),
    progress=st.one_of(st.just(False), st.sampled_from([1, "no", None])),
    desc=st.sampled_from(["sweep", 3]),
)
def test_fuzz_sweep_options(points, evaluate, path, progress, desc):
    with tempfile.TemporaryDirectory() as tmp:
        where = Path(tmp) / "s.jsonl" if path == "file" else path
        try:
            out = sweep(points, evaluate, where, progress=progress, desc=desc)
        except (TypeError, ValueError) as e:
            assert any(n in str(e) for n in ("points", "evaluate", "path", "progress", "desc")) or (
                "result" in str(e) and "point" in str(e)
            ), e
        else:
            assert isinstance(out, list) and len(out) == len(points)
