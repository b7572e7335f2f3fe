"""Low-level stage before SCS (scs_jax.low_level.LowLevelStage; thesis §3.1.2, Fig. 9).

Oracle: the documented composition written out trial by trial in plain Python:
`redundant_check` of each set, the reduced model declared by hand (σ of each fused
sensor from the sensors left, in NumPy), `scs_jax.diagnose` on it, suspects mapped by
name. Hand model: u --g1 (×2)--> x --g2 (×0.5)--> y; sensor su at u, a triplex x1..x3 at
x, a duplex ya, yb at y, and a group {g1, su}.
"""

import math

import numpy as np
import pytest

import scs_jax
from scs_jax._testing import low_level
from scs_jax.apps.spacecraft import SpacecraftParams
from scs_jax.apps.spacecraft.model import spacecraft_model
from scs_jax.low_level import LowLevelStage, redundant_check

PFA, SCS_PFA = 0.01, 0.01
SIG = {"su": 0.05, "x1": 0.1, "x2": 0.15, "x3": 0.2, "ya": 0.04, "yb": 0.06}
NODE = {"su": "u", "x1": "x", "x2": "x", "x3": "x", "ya": "y", "yb": "y"}
TRUTH = {"su": 1.0, "x1": 2.0, "x2": 2.0, "x3": 2.0, "ya": 1.0, "yb": 1.0}
SETS = {"xs": ("x1", "x2", "x3"), "ys": ("ya", "yb")}
NAMES = tuple(SIG)


def _components():
    return [scs_jax.Gain("g1", "u", "x", k=2.0), scs_jax.Gain("g2", "x", "y", k=0.5)]


def _model(sensors=NAMES, groups=(("pair", ("g1", "su")),)):
    sensors = [scs_jax.Sensor(s, NODE[s], SIG[s]) for s in sensors]
    return scs_jax.Model(_components(), sensors, [scs_jax.Group(*g) for g in groups]).build()


def _fused(sigmas):
    return 1 / math.sqrt(sum(1 / s**2 for s in sigmas))


def _readings(rng, n, bias=None, missing=()):
    z = np.array([[TRUTH[s] + SIG[s] * rng.standard_normal() for s in NAMES] for _ in range(n)])
    for s, b in (bias or {}).items():
        z[:, NAMES.index(s)] += b
    for s in missing:
        z[:, NAMES.index(s)] = np.nan
    return z


def _mixed(rng):
    """Nominal trials, biases that the low level or SCS must catch, missing sensors."""
    return np.concatenate(
        [
            _readings(rng, 8),
            _readings(rng, 6, {"x2": 2.0}),  # triplex: isolated, SCS sees the pair
            _readings(rng, 4, {"x3": 0.5}),
            _readings(rng, 6, {"ya": 0.5}),  # duplex: rejected, both suspect
            _readings(rng, 4, {"su": 0.5}),  # SCS only
            _readings(rng, 4, {"x1": 0.3, "x2": 0.3, "x3": 0.3}),  # common cause: SCS
            _readings(rng, 4, missing=("x1",)),
            _readings(rng, 4, {"x3": 2.0}, missing=("x1",)),  # 2 left: cannot isolate
            _readings(rng, 4, {"ya": 0.5}, missing=("yb",)),  # 1 left: σ of ya alone
            _readings(rng, 2, missing=("ya", "yb")),  # none left: NaN to SCS
            _readings(rng, 4, {"x1": 2.0, "ya": 0.6}),  # both sets at once
        ]
    )


def _python_composition(z):
    """Per trial: (detected, suspect names, σ of xs, σ of ys), the documented way."""
    declared = scs_jax.Model(
        _components(),
        [
            scs_jax.Sensor("su", "u", SIG["su"]),
            scs_jax.Sensor("xs", "x", 1.0),
            scs_jax.Sensor("ys", "y", 1.0),
        ],
        [scs_jax.Group("pair", ("g1", "su"))],
    ).build()
    out = []
    for row in z:
        fused, sigma, suspects, rejected = [row[0]], {}, set(), False
        for name, members in SETS.items():
            cols = [NAMES.index(s) for s in members]
            ll = redundant_check(row[None, cols], np.array([SIG[s] for s in members]), PFA)
            iso = int(ll.isolated[0])
            avail = [s for s, c in zip(members, cols, strict=True) if not np.isnan(row[c])]
            left = [s for s in avail if iso < 0 or s != members[iso]]
            sigma[name] = _fused(SIG[s] for s in (left or members))
            fused.append(float(ll.fused[0]))
            rejected |= bool(ll.reject[0])
            if iso >= 0:
                suspects.add(members[iso])
            if bool(ll.suspect_set[0]):
                suspects |= set(avail)
        model = declared.with_sigma(xs=sigma["xs"], ys=sigma["ys"])
        diag = scs_jax.diagnose(model, np.array([fused]), pfa=SCS_PFA)
        for name in diag.suspect_names(0):
            if name in SETS:
                suspects |= {s for s in SETS[name] if not np.isnan(row[NAMES.index(s)])}
            else:
                suspects.add(name)
        out.append((rejected or bool(diag.detected[0]), suspects, sigma["xs"], sigma["ys"]))
    return out


@pytest.fixture(scope="module")
def stage():
    return LowLevelStage(_model(), SETS, pfa=PFA)


def test_low_level_stage_equals_python_composition_per_trial(stage):
    z = _mixed(np.random.default_rng(3))
    staged = stage.diagnose(z, pfa=SCS_PFA)
    expected = _python_composition(z)
    assert staged.candidate_names == stage.model.candidate_names
    assert staged.suspects.shape == (z.shape[0], len(stage.model.candidate_names))
    for t, (det, sus, sx, sy) in enumerate(expected):
        assert bool(staged.detected[t]) == det, t
        assert set(staged.suspect_names(t)) == sus, t
        assert bool(staged.isolated[t]) == bool(sus), t
        np.testing.assert_allclose(np.asarray(staged.scs_sigma[t]), [sx, sy], rtol=1e-12)
    # The mix exercises every branch: isolation, whole-set suspects, SCS-only suspects.
    iso = np.asarray(staged.low_level["xs"].isolated)
    assert (iso >= 0).sum() >= 8 and np.asarray(staged.low_level["ys"].suspect_set).sum() >= 8
    assert any("su" in s for _, s, _, _ in expected)


def test_low_level_stage_reduced_model_sigma(stage):
    red = stage.reduced
    assert red.sensor_names == ("su", "xs", "ys")
    assert red.component_names == ("g1", "g2")
    assert [red.node_names[v] for v in red.sensor_node] == ["u", "x", "y"]
    expected = [SIG["su"], _fused([0.1, 0.15, 0.2]), _fused([0.04, 0.06])]
    np.testing.assert_allclose(np.asarray(red.sensor_sigma), expected, rtol=1e-12)
    assert red.group_names == ("pair",) and red.object_index("pair") == (0, 2)
    np.testing.assert_array_equal(stage.set_sigma["xs"], [0.1, 0.15, 0.2])


def test_low_level_stage_triplex_bias_isolates_that_sensor(stage):
    z = _readings(np.random.default_rng(5), 32, {"x2": 15 * SIG["x2"]})
    staged = stage.diagnose(z, pfa=SCS_PFA)
    x2 = staged.candidate_names.index("x2")
    assert staged.suspects.dtype == bool and bool(np.all(staged.suspects[:, x2]))
    assert bool(np.all(staged.detected))
    np.testing.assert_array_equal(np.asarray(staged.low_level["xs"].isolated), 1)
    # SCS saw the pair x1, x3 with its own σ, and (fault removed) mostly nothing.
    np.testing.assert_allclose(np.asarray(staged.scs_sigma[:, 0]), _fused([0.1, 0.2]), rtol=1e-6)
    assert np.asarray(staged.scs.detected).mean() < 0.2
    assert np.asarray(staged.suspects).sum(axis=1).mean() < 1.5


def test_low_level_stage_duplex_rejection_makes_both_suspect(stage):
    z = _readings(np.random.default_rng(6), 32, {"ya": 12 * SIG["ya"]})
    staged = stage.diagnose(z, pfa=SCS_PFA)
    ll = staged.low_level["ys"]
    assert bool(np.all(ll.reject)) and bool(np.all(ll.suspect_set))
    np.testing.assert_array_equal(np.asarray(ll.isolated), -1)
    for s in ("ya", "yb"):
        assert bool(np.all(staged.suspects[:, staged.candidate_names.index(s)]))
    assert bool(np.all(staged.detected))
    single = stage.diagnose(z.astype(np.float32), pfa=SCS_PFA)  # float32 in, float32 through
    assert single.low_level["ys"].fused.dtype == np.float32
    np.testing.assert_array_equal(np.asarray(single.suspects), np.asarray(staged.suspects))


def test_low_level_stage_missing_sensor_is_never_suspect(stage):
    z = _readings(np.random.default_rng(7), 16, {"ya": 0.6}, missing=("yb",))
    staged = stage.diagnose(z, pfa=SCS_PFA)
    assert not np.any(staged.suspects[:, staged.candidate_names.index("yb")])
    assert bool(np.all(staged.suspects[:, staged.candidate_names.index("ya")]))
    np.testing.assert_allclose(np.asarray(staged.scs_sigma[:, 1]), SIG["ya"], rtol=1e-12)
    assert staged.suspect_names(-16) == staged.suspect_names(0)
    with pytest.raises(IndexError, match=r"trial 16 is outside this batch of 16 trials"):
        staged.suspect_names(16)


def test_low_level_stage_second_call_does_not_recompile(stage):
    z = _readings(np.random.default_rng(8), 32)
    stage.diagnose(z, pfa=SCS_PFA)
    before = low_level._batch._cache_size()
    stage.diagnose(z + 0.01, pfa=SCS_PFA)
    assert low_level._batch._cache_size() == before


def test_low_level_stage_builds_on_redundant_spacecraft():
    model = spacecraft_model(SpacecraftParams(redundant_accel=True))
    sets = {f"accel_a{k}": (f"accel_{k}", f"accel2_{k}") for k in "xyz"}
    stage = LowLevelStage(model, sets, pfa=0.01)
    assert stage.reduced.n_sensors == model.n_sensors - 3
    i = stage.reduced.sensor_names.index("accel_ax")
    assert stage.reduced.node_names[stage.reduced.sensor_node[i]] == "ax"
    p = SpacecraftParams(redundant_accel=True)
    np.testing.assert_allclose(
        float(stage.reduced.sensor_sigma[i]), _fused([p.accel_sd, p.accel2_sd]), rtol=1e-12
    )
    assert stage.reduced.node_names == model.node_names


@pytest.mark.parametrize(
    "sets, match",
    [
        ({"s": ("x1", "ya")}, r"Set 's' mixes nodes: 'x1' is at node 'x' but 'ya' at 'y'"),
        ({"a": ("x1", "x2"), "b": ("x2", "x3")}, r"Sensor 'x2' is in sets 'a' and 'b'"),
        ({"s": ("x1", "x1")}, r"Sensor 'x1' is twice"),
        ({"s": ("x1", "x9")}, r"Set 's' names unknown sensor 'x9'"),
        ({"s": ("x1",)}, r"Set 's' holds 1 sensor\(s\) \('x1',\): a redundant set needs"),
        ({"s": "x1"}, r"Set 's': give a tuple of sensor names"),
        ({"g1": ("x1", "x2")}, r"Set name 'g1' is already a component, sensor or group"),
        ({}, r"sets must be a non-empty"),
    ],
)
def test_low_level_stage_rejects_bad_sets(sets, match):
    with pytest.raises(ValueError, match=match):
        LowLevelStage(_model(), sets, pfa=PFA)


def test_low_level_stage_rejects_bad_model_and_calls(stage):
    partial = _model(groups=(("xg", ("x1", "x2")),))
    with pytest.raises(ValueError, match=r"Group 'xg' holds \['x1', 'x2'\] but not all of set"):
        LowLevelStage(partial, SETS, pfa=PFA)
    exact = scs_jax.Model(_components(), [("x1", "x", 0.0), ("x2", "x", 0.1)]).build()
    with pytest.raises(ValueError, match=r"Set 's': sensor 'x1' has sigma 0.0"):
        LowLevelStage(exact, {"s": ("x1", "x2")}, pfa=PFA)
    with pytest.raises(ValueError, match=r"pfa must"):
        LowLevelStage(_model(), SETS, pfa=1.5)
    with pytest.raises(ValueError, match=r"model must be a built model"):
        LowLevelStage(scs_jax.Model(_components()), SETS, pfa=PFA)
    with pytest.raises(ValueError, match=r"single candidates only; got candidates='pairs'"):
        stage.diagnose(np.zeros((2, 6)), candidates="pairs")
    with pytest.raises(ValueError, match=r"readings must have shape \[batch >= 1, n_sensors=6\]"):
        stage.diagnose(np.zeros((2, 4)))
