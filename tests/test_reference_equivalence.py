"""The jitted engine against the plain per-trial reference, on random models.

`tests/strategies.py` grows random loop-free models (gain chains, trees, 2–3-input
adders, linear and user-function components with forward and reverse relations, several
sensors per node, some exact, random groups, per-trial parameters) and simulates their
readings with random faults and missing values. Engine (float64, jacfwd) and reference
(NumPy, finite differences) must agree exactly on detected / suspects / isolated / dof
and reject, and on every node statistic to RTOL, ATOL (inf where inf).

Tolerance: the reference's central differences give Jacobians to ~1e-10 relative, so
variances and D agree to a few 1e-10: |ΔD| / max(|D|, 1) is at most 2.4e-10 over the
36 default models and 7.1e-10 over 180 (SCS_REFERENCE_TOPOLOGIES=60, VARIANTS=3);
RTOL = ATOL = 1e-9. Estimates: see `assert_equivalent`.
A decision may legitimately differ only where a statistic lies within that tolerance of
its threshold in some suspension; such trials would be excluded and counted (none are).

The engine compiles once per model structure, consistency test and isolation method
(seconds each for "vmap", ~10x that for "planned"), so each random topology carries
VARIANTS parameterizations (array leaves only: one compile) of BATCH trials. Default:
6 topologies x 3 variants x 32 trials, chi-square, isolation by "vmap" (576 cases) and
by "planned" on one (96; NaN-free trials use its complete-readings closures);
FixedThreshold (96), Percent (64), per-node P(FA) as a dict with and without
compaction (64), all pairs by both methods on one topology (64; "planned" composes
pairs from singles), custom candidate lists by both (128):
1344 engine-vs-reference comparisons, plus the lane-layout detection against the
per-trial one on three topologies. SCS_REFERENCE_TOPOLOGIES / _VARIANTS / _PLANNED /
_PAIRS ("all", or "0,3") widen the sweep; with _PLANNED=all _PAIRS=all (6 topologies)
every comparison held (2026-12-16, 15 min).
"""

import functools
import logging
import os

import equinox as eqx
import jax
import numpy as np
import pytest
from strategies import random_case

from scs_jax import diagnosis as engine
from scs_jax._testing import one_pass, reference, validate_params
from scs_jax.consistency import ChiSquare, FixedThreshold, Percent
from scs_jax.examples.adder_gains import adder_gains, adder_gains_readings
from scs_jax.model import Gain, Model, Sensor
from scs_jax.modes import threshold_table
from scs_jax.suspensions import candidate_masks

TOPOLOGIES = int(os.environ.get("SCS_REFERENCE_TOPOLOGIES", 6))
VARIANTS = int(os.environ.get("SCS_REFERENCE_VARIANTS", 3))
# Topologies also isolated with method="planned" (~10x the compile time of "vmap"), or "all".
_PLANNED = os.environ.get("SCS_REFERENCE_PLANNED", "4")
PLANNED = range(TOPOLOGIES) if _PLANNED == "all" else [int(t) for t in _PLANNED.split(",")]
# Topologies diagnosed with all pairs (the reference's pairs are slow), or "all".
_PAIRS = os.environ.get("SCS_REFERENCE_PAIRS", "1")
PAIRS = range(TOPOLOGIES) if _PAIRS == "all" else [int(t) for t in _PAIRS.split(",")]
BATCH = 32
RTOL = ATOL = 1e-9
MAX_EXCLUDED = 1  # per model and test; see `_near_threshold`


@functools.cache
def _case(topology: int, variant: int = 0):
    case = random_case(topology, variant, batch=BATCH)
    return case, case.declared.build()


def _near_threshold(model, case, trial: int, test, candidates) -> bool:
    """Whether some node's statistic lies within tolerance of its threshold, in the
    unsuspended run or under some candidate, for the reference (a decision boundary)."""
    _, masks = candidate_masks(model, candidates)
    params = {c: {f: v[trial] for f, v in fs.items()} for c, fs in case.params.items()}
    t = reference._Trial(model, case.readings[trial], params)
    for mask in [np.zeros(model.n_objects, bool), *masks]:
        for _, stat, _, thr, _, _ in reference.check(t.values(mask), test):
            if np.isfinite(stat) and abs(stat - thr) <= RTOL * max(abs(thr), 1.0) + ATOL:
                return True
    return False


def assert_equivalent(model, case, eng, ref, test, candidates="singles") -> int:
    """Assert engine == reference; returns the number of excluded (boundary) trials."""
    assert eng.candidate_names == ref.candidate_names
    e = jax.tree.map(np.asarray, tuple(eng.nodes))
    e = type(ref.nodes)(*e)
    np.testing.assert_array_equal(e.dof, ref.nodes.dof)
    np.testing.assert_array_equal(np.isinf(e.statistic), np.isinf(ref.nodes.statistic))
    fin = np.isfinite(ref.nodes.statistic)
    np.testing.assert_allclose(e.statistic[fin], ref.nodes.statistic[fin], rtol=RTOL, atol=ATOL)
    np.testing.assert_allclose(e.threshold, ref.nodes.threshold, rtol=RTOL)
    # x̂ moves with the weights' rounding by at most ~RTOL · sqrt(D · var x̂) (Cauchy–Schwarz).
    seen = np.isfinite(ref.nodes.estimate)  # nodes with at least one value
    x_e, x_r = e.estimate[seen], ref.nodes.estimate[seen]
    slack = np.sqrt(np.where(fin, ref.nodes.statistic, 0.0)[seen] * ref.nodes.variance[seen])
    bad = np.abs(x_e - x_r) > RTOL * (np.abs(x_r) + 10 * slack) + ATOL
    assert not bad.any(), f"estimates differ: engine {x_e[bad]}, reference {x_r[bad]}"
    np.testing.assert_allclose(e.variance, ref.nodes.variance, rtol=RTOL, atol=0)  # inf: unseen

    rows = np.asarray(eng.detected) != ref.detected
    rows |= np.any(e.reject != ref.nodes.reject, axis=1)
    rows |= np.any(np.asarray(eng.suspects) != ref.suspects, axis=1)
    rows |= np.asarray(eng.isolated) != ref.isolated
    excluded = 0
    for t in np.flatnonzero(rows):
        if not _near_threshold(model, case, t, test, candidates):
            raise AssertionError(
                f"trial {t} ({case.faults[t]}): engine detected={bool(eng.detected[t])} "
                f"suspects={eng.suspect_names(t)}; reference detected={bool(ref.detected[t])} "
                f"suspects={ref.suspect_names(t)}"
            )
        excluded += 1
    return excluded


def _compare(topology, variant, test_of, candidates="singles", methods=("vmap",), **kw):
    """Reference once; engine under each isolation method; returns the reference."""
    case, model = _case(topology, variant)
    test = test_of(case)
    ref = reference.diagnose(
        model, case.readings, test=test, params=case.params, candidates=candidates
    )
    for method in methods:
        eng = engine.diagnose(
            model,
            case.readings,
            test=test,
            params=case.params,
            candidates=candidates,
            method=method,
            **kw,
        )
        assert assert_equivalent(model, case, eng, ref, test, candidates) <= MAX_EXCLUDED
    return ref


def _chi_square(case):
    return ChiSquare(case.pfa)


@pytest.mark.parametrize("topology", range(TOPOLOGIES))
def test_random_models_chi_square(topology):
    methods = ("vmap", "planned") if topology in PLANNED else ("vmap",)
    detected = []
    for variant in range(VARIANTS):
        detected.append(_compare(topology, variant, _chi_square, methods=methods).detected)
    detected = np.concatenate(detected)
    assert detected.any() and not detected.all(), "a dull topology: tune the generator"


def test_random_models_fixed_threshold():
    for variant in range(VARIANTS):
        _compare(0, variant, lambda c: FixedThreshold(c.ft))


def test_random_models_percent():
    for variant in range(2):
        _compare(3, variant, lambda c: Percent(c.percent))


def test_per_node_pfa_dict_and_every_trial_isolated():
    case, model = _case(0)
    pfa = dict(zip(model.node_names[::2], case.pfa[::2], strict=True))  # others: 0.01
    test = ChiSquare(np.array([pfa.get(n, 0.01) for n in model.node_names]))
    ref = reference.diagnose(model, case.readings, pfa=pfa, params=case.params)
    for compact in (True, False):
        eng = engine.diagnose(
            model, case.readings, pfa=pfa, params=case.params, method="vmap", compact=compact
        )
        assert assert_equivalent(model, case, eng, ref, test) <= MAX_EXCLUDED


@pytest.mark.slow  # ~90 s: the reference's pairs; planned pairs = vmap pairs in test_engine
@pytest.mark.parametrize("topology", PAIRS)
def test_random_model_pairs(topology):
    # "planned" composes each pair from its two singles: exact, so equal to the reference.
    _compare(topology, 0, _chi_square, "pairs", methods=("vmap", "planned"))


@pytest.mark.slow  # ~40 s
def test_random_model_custom_candidates():
    _, model = _case(2)  # a non-tree
    rng = np.random.default_rng(0)
    objs = list(model.object_names)
    pair = tuple(rng.choice(objs, 2, replace=False))
    custom = [*rng.choice(objs, 3, replace=False), pair, pair[0]]
    # A pair with one single present is a base; with both (below) it is composed.
    _compare(2, 0, _chi_square, [*custom, *model.group_names], methods=("vmap", "planned"))
    _compare(2, 1, _chi_square, [pair[1], *custom], methods=("vmap", "planned"))


def test_nan_in_one_trial_changes_nothing_in_the_others():
    case, model = _case(0)
    test = ChiSquare(case.pfa)  # the shapes compiled above
    base = engine.diagnose(model, case.readings, test=test, params=case.params, method="vmap")
    readings = case.readings.copy()
    readings[0, :] = np.nan
    readings[1, np.flatnonzero(np.isfinite(readings[1]))[0]] = np.nan
    other = engine.diagnose(model, readings, test=test, params=case.params, method="vmap")
    rest = slice(2, None)
    for name in ("detected", "suspects", "isolated"):
        np.testing.assert_array_equal(
            np.asarray(getattr(base, name))[rest], np.asarray(getattr(other, name))[rest]
        )
    for x, y in zip(base.nodes, other.nodes, strict=True):
        np.testing.assert_array_equal(np.asarray(x)[rest], np.asarray(y)[rest])
    assert not bool(other.detected[0])  # nothing at all was read


def test_missing_sensor_diagnoses_as_the_model_without_it():
    case, model = _case(0)
    grouped = {m for g in case.declared.groups for m in g.members}
    gone = next(s for s in case.declared.sensors if s.name not in grouped)
    j = model.sensor_names.index(gone.name)
    d = case.declared
    without = Model(d.components, [s for s in d.sensors if s != gone], d.groups, d.nodes).build()
    with_nan = case.readings.copy()
    with_nan[:, j] = np.nan
    dropped = np.delete(case.readings, j, axis=1)
    test = ChiSquare(case.pfa)
    keep = [i for i, n in enumerate(model.candidate_names) if n != gone.name]
    for impl in (engine, reference):
        kw = {"method": "vmap"} if impl is engine else {}
        a = impl.diagnose(model, with_nan, test=test, params=case.params, **kw)
        b = impl.diagnose(without, dropped, test=test, params=case.params, **kw)
        np.testing.assert_array_equal(a.detected, b.detected)
        np.testing.assert_array_equal(np.asarray(a.suspects)[:, keep], b.suspects)
        absent = model.candidate_names.index(gone.name)
        assert not np.any(np.asarray(a.suspects)[:, absent])  # suspending it changes nothing
        for x, y in zip(a.nodes, b.nodes, strict=True):
            np.testing.assert_array_equal(x, y)


def test_random_joins_that_close_a_loop_are_named_by_build():
    loops = [_case(t)[0].loop for t in range(TOPOLOGIES)]
    joins = [
        [c.name for c in _case(t)[0].declared.components if "join" in c.name]
        for t in range(TOPOLOGIES)
    ]
    assert any(loops), "no random join closed a loop: widen the sweep"
    for loop, join in zip(loops, joins, strict=True):
        if loop is not None:
            assert loop.startswith("Propagation loop: ") and f"'{join[0]}: " in loop


def test_loopy_model_is_refused_by_one_pass_and_by_the_reference():
    sensors = [Sensor("su", "u", 0.1), Sensor("sm", "m", 0.1)]
    loopy = Model([Gain("g1", "u", "m", k=2.0), Gain("g2", "u", "m", k=3.0)], sensors).build()
    with pytest.raises(ValueError, match=r"Propagation loop: .*g1.*g2|Propagation loop: .*g2.*g1"):
        engine.diagnose(loopy, np.ones((1, 2)))
    # The reference finds the same loop on its own: swap a loop into a built model.
    model = Model(
        [Gain("g1", "u", "m", k=2.0), Gain("g2", "u", "w", k=3.0)],
        [*sensors, Sensor("sw", "w", 0.1)],
    ).build()
    looped = eqx.tree_at(lambda m: m.components[1], model, Gain("g2", "u", "m", k=3.0))
    with pytest.raises(ValueError, match="Propagation loop: .*g1: u -> m"):
        reference.propagate(looped, np.full(3, np.nan), np.zeros(5, bool))


@pytest.mark.parametrize("impl", [engine, reference], ids=["engine", "reference"])
def test_adder_gains_figs_4_to_7(impl):
    model = adder_gains()
    nominal = impl.diagnose(model, adder_gains_readings(10.0), pfa=0.01)
    assert not bool(nominal.detected[0])
    fault = impl.diagnose(model, adder_gains_readings(0.0), pfa=0.01)
    assert bool(fault.detected[0]) and bool(fault.isolated[0])
    assert set(fault.suspect_names(0)) == {"adder", "s_sensor"}  # both gains exonerated
    values = reference.propagate(model, adder_gains_readings(0.0)[0], np.zeros(8, bool))
    at_m = values[model.node_index("m")]
    assert [v.origin for v in at_m] == ["sensor m_sensor", "gain_1: u -> m", "adder: s, n -> m"]
    np.testing.assert_allclose([v.value for v in at_m], [2.0, 2.0, -8.0])
    np.testing.assert_allclose([v.variance for v in at_m], [1e-4, 4e-4, 2e-4], rtol=1e-9)


@pytest.mark.filterwarnings("ignore::scs_jax.model.RedundancyWarning")
def test_node_without_values_has_infinite_variance():
    model = Model([Gain("g", "u", "m", k=2.0)], [Sensor("sm", "m", 0.1)]).build()
    eng = engine.diagnose(model, np.array([[np.nan]]))
    ref = reference.diagnose(model, np.array([[np.nan]]))
    assert np.isinf(ref.nodes.variance).all() and np.isnan(ref.nodes.estimate).all()
    assert np.isinf(np.asarray(eng.nodes.variance)).all()  # its estimate is a placeholder
    assert not bool(eng.detected[0]) and not bool(ref.detected[0])


def test_a_new_gain_value_compiles_nothing(caplog):
    def build(k):
        sensors = [Sensor("su", "u", 0.1), Sensor("sm", "m", 0.1)]
        return Model([Gain("g", "u", "m", k=k)], sensors).build()

    z = np.array([[1.0, 2.0], [1.0, 9.0]])
    engine.diagnose(build(2.0), z)
    with jax.log_compiles(True), caplog.at_level(logging.DEBUG, logger="jax"):
        engine.diagnose(build(2.5), z)
    assert not [r for r in caplog.records if r.getMessage().startswith("Compiling")]


@pytest.mark.parametrize("topology", range(0, TOPOLOGIES, 2))
def test_lane_detection_equals_per_trial_detection(topology):
    # Large batches detect with the lane-layout kernel: the same decisions, and the same
    # numbers up to the order of floating-point sums (a few ulp).
    from scs_jax._testing import lanes

    case, model = _case(topology, 1)
    tests = [ChiSquare(case.pfa)]
    if topology == 0:
        tests += [FixedThreshold(case.ft), Percent(case.percent)]
    for test in tests:
        table = threshold_table(model, test, case.readings.dtype)
        params = validate_params(model, case.params, case.readings.shape[0])
        want = one_pass._detect(model, case.readings, params, test, table)
        got = lanes.detect(model, case.readings, params, test, table)
        for name, a, b in zip(want._fields, want, got, strict=True):
            if name in ("reject", "dof", "threshold"):
                np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=name)
            else:
                np.testing.assert_allclose(np.asarray(b), np.asarray(a), 1e-12, 1e-12, err_msg=name)
