"""Per-node threshold tuning (issue #5): the surrogate's gradients against finite
differences, masking (dof 0, D = inf, NaN), untested nodes, the optax-style init/update
pair, exact coordinate search, the analytic baseline, numbers recorded before the module
became a package (issue 15), and on the spacecraft: held-out gain over the best uniform
P(FA), the system P(FA) bound on held-out trials, the benchmark's outputs and the notebook."""

import importlib.util
import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
import scipy.stats

from scs_jax import tuning as tu
from scs_jax.consistency import ChiSquare
from scs_jax.examples.adder_gains import adder_gains
from scs_jax.montecarlo import Trials
from scs_jax.stats import optimal_pfa

ROOT = Path(__file__).resolve().parents[1]


def _synthetic(seed=0, n_nominal=600, per_mode=300, special=True):
    """Four nodes: 0 (dof 1) and 1 (dof 2) see mode 0 and mode 1, node 2 (dof 3) sees
    mode 1 only, node 3 is never tested. Optionally a D = +inf, a NaN, a D = 0, and a
    trial where node 1 has dof 1 (a missing value)."""
    rng = np.random.default_rng(seed)
    dofs = np.array([1, 2, 3, 0])
    lam = np.array([[9.0, 6.0, 0.0, 0.0], [4.0, 8.0, 10.0, 0.0]])
    mode = np.concatenate([np.full(n_nominal, -1), np.zeros(per_mode, int), np.ones(per_mode, int)])
    nc = np.where(mode[:, None] >= 0, lam[np.maximum(mode, 0)], 0.0)
    dof = np.broadcast_to(dofs, (mode.size, 4)).copy()
    stat = np.where(dof > 0, rng.noncentral_chisquare(np.maximum(dof, 1), nc), 0.0)
    if special:
        stat[n_nominal, 0] = np.inf  # exact-value conflict in a faulty trial
        stat[1, 2] = np.nan  # a NaN statistic never rejects
        stat[2, 1] = 0.0
        dof[3, 1] = 1  # a missing value: node 1 has dof 1 in trial 3
    return tu.TrialStats(
        jnp.asarray(stat), jnp.asarray(dof, jnp.int32), jnp.asarray(mode, jnp.int32), 3
    )


W = np.array([0.7, 0.3])


def test_surrogate_gradient_matches_finite_differences():
    stats = _synthetic()
    theta = jnp.log(jnp.array([0.02, 0.05, 0.01, 0.01])) - jnp.log1p(
        -jnp.array([0.02, 0.05, 0.01, 0.01])
    )
    for tau in (0.5, 0.1):

        def f(th, tau=tau):
            return tu.rates(th, stats, W, tau=tau).fom

        g = np.asarray(jax.jit(jax.grad(f))(theta))
        assert np.all(np.isfinite(g))
        assert g[3] == 0.0  # never tested: no gradient
        eps = 1e-5
        for i in range(3):
            e = jnp.zeros(4).at[i].set(eps)
            fd = (float(f(theta + e)) - float(f(theta - e))) / (2 * eps)
            assert g[i] == pytest.approx(fd, rel=1e-6, abs=1e-9), (tau, i)


def test_gradient_finite_at_extreme_pfa_and_inf():
    stats = _synthetic()
    for p in (1e-12, 0.5):
        theta = jnp.full(4, math.log(p) - math.log1p(-p))
        g = jax.jit(jax.grad(lambda th: tu.rates(th, stats, W, tau=0.05).fom))(theta)
        assert np.all(np.isfinite(np.asarray(g)))


def test_surrogate_tends_to_hard_rates():
    stats = _synthetic(special=False)
    theta = jnp.full(4, math.log(0.03 / 0.97))
    hard = tu.rates(theta, stats, W)
    soft = tu.rates(theta, stats, W, tau=1e-6)
    np.testing.assert_allclose(np.asarray(soft.pmd_modes), np.asarray(hard.pmd_modes), atol=1e-9)
    assert float(soft.pfa) == pytest.approx(float(hard.pfa), abs=1e-9)


def test_hard_rates_by_hand():
    stats = _synthetic()
    pfa = np.array([0.02, 0.05, 0.01, 0.3])
    r = tu.rates(jnp.log(pfa / (1 - pfa)), stats, W)
    stat, dof, mode = (np.asarray(x) for x in (stats.statistic, stats.dof, stats.mode))
    thr = scipy.stats.chi2.isf(pfa[None, :], np.maximum(dof, 1))
    with np.errstate(invalid="ignore"):
        det = np.any((dof > 0) & (stat > thr), axis=1)
    assert float(r.pfa) == pytest.approx(det[mode < 0].mean(), abs=1e-12)
    pmd = [1 - det[mode == k].mean() for k in (0, 1)]
    np.testing.assert_allclose(np.asarray(r.pmd_modes), pmd, atol=1e-12)
    assert float(r.fom) == pytest.approx(1 - (det[mode < 0].mean() + W @ pmd) / 2, abs=1e-12)


def test_tune_keeps_untested_nodes_and_improves():
    stats = _synthetic(special=False)
    init = np.array([0.01, 0.01, 0.01, 0.123])
    res = tu.tune(stats, W, init=init, steps=60)
    assert res.values[3] == pytest.approx(0.123, rel=1e-12)
    assert list(res.tested) == [True, True, True, False]
    assert res.history["hard_fom"][-1] >= res.history["hard_fom"][0]
    assert res.history["values"].shape == (60, 4)
    assert np.all(np.isfinite(res.history["loss"]))
    # the returned test is the engine's, with these P(FA)
    np.testing.assert_allclose(np.asarray(res.test.pfa), res.values)


def test_tune_in_float32():
    s = _synthetic(special=False)
    stats = tu.TrialStats(s.statistic.astype(jnp.float32), s.dof, s.mode, s.max_dof)
    res = tu.tune(stats, W, steps=10)
    assert res.theta.dtype == np.float32 and np.all(np.isfinite(res.theta))
    assert res.history["hard_fom"][-1] >= res.history["hard_fom"][0]


def test_tune_accepts_any_optax_transformation_and_does_not_retrace():
    stats = _synthetic(special=False)
    opt = optax.chain(optax.clip_by_global_norm(1.0), optax.sgd(5.0, momentum=0.9))
    res = tu.tune(stats, W, optimizer=opt, steps=5, tau=0.2)
    assert np.all(np.isfinite(res.theta))
    from scs_jax._testing import tuning_gradient

    _step_jit = tuning_gradient._step_jit

    size = _step_jit._cache_size()
    tu.tune(stats, W, optimizer=opt, steps=5, tau=0.2, init=0.02)
    assert _step_jit._cache_size() == size


def test_tune_fresh_trials_each_step():
    batches = {}

    def data(step):
        batches[step] = _synthetic(seed=step, special=False)
        return batches[step]

    res = tu.tune(data, W, steps=8, tau=(0.3, 0.1))
    assert sorted(batches) == list(range(8))
    assert np.all(np.isfinite(res.values)) and res.values[3] == pytest.approx(0.01)


def _hard_pfa(stats, pfa):
    """System P(FA) of the nominal trials, scipy thresholds (an independent oracle)."""
    stat, dof, mode = (np.asarray(x) for x in (stats.statistic, stats.dof, stats.mode))
    thr = scipy.stats.chi2.isf(pfa[None, :], np.maximum(dof, 1))
    det = np.any((dof > 0) & (stat > thr), axis=1)
    return float(det[mode < 0].mean())


def test_bound_is_met_on_calibration_trials():
    stats = _synthetic(special=False, n_nominal=2000)
    # Default: every other nominal trial is kept from the optimizer and checked at the end.
    from scs_jax._testing import tuning_data

    _split_nominal = tuning_data._split_nominal

    res = tu.tune(stats, W, steps=40, max_system_pfa=0.02, bound_z=1.0)
    _, cal = _split_nominal(stats)
    q = _hard_pfa(cal, res.values)
    assert q + math.sqrt(q * (1 - q) / 1000) <= 0.02
    assert res.history["multiplier"].shape == (40,)
    # An explicit calibration set.
    other = _synthetic(seed=7, special=False, n_nominal=3000)
    res = tu.tune(stats, W, steps=40, max_system_pfa=0.01, calibration=other)
    assert _hard_pfa(other, res.values) <= 0.01
    assert res.history["calibration_shift"][0] <= 0


def test_ft_parametrization_and_tune_ft():
    rng = np.random.default_rng(1)
    mode = np.concatenate([np.full(400, -1), np.zeros(200, int)])
    r = np.abs(rng.normal(size=(600, 2))) * np.array([1.0, 10.0])
    r[mode == 0, 0] += 3.0
    stats = tu.TrialStats(
        jnp.asarray(r), jnp.ones((600, 2), jnp.int32), jnp.asarray(mode, jnp.int32), 1
    )
    res = tu.tune_ft(stats, [1.0], steps=30)
    det = np.any(r > res.values[None, :], axis=1)
    fom = 1 - (det[mode < 0].mean() + (1 - det[mode == 0].mean())) / 2
    assert float(tu.rates(res.theta, stats, [1.0], param=tu.LogThreshold()).fom) == pytest.approx(
        fom
    )
    assert fom > 0.9
    assert res.values[1] > r[:, 1].max()  # the uninformative node is switched off


def _brute_node(stats, w, param, cuts, i):
    """Best hard cost over every cut of node i, the others fixed."""
    scores = param.scores(stats.statistic, stats.dof)
    s = np.unique(scores[:, i][np.isfinite(scores[:, i])])
    lo, hi = param.cut_range()
    cands = np.concatenate([[lo], (s[:-1] + s[1:]) / 2, [param.top_cut(s[-1])]])
    best = -np.inf
    for c in cands:
        cc = cuts.copy()
        cc[i] = c
        best = max(best, float(tu.rates(param.from_cut(cc), stats, w, param=param).fom))
    return best


def test_coordinate_search_is_coordinatewise_optimal():
    stats = _synthetic(special=False, n_nominal=300, per_mode=150)
    param = tu.PfaLogits()
    res = tu.coordinate_search(stats, W, init=0.01)
    fom = float(tu.rates(res.theta, stats, W).fom)
    cuts = param.cut(res.theta)
    for i in range(3):
        assert _brute_node(stats, W, param, cuts, i) <= fom + 1e-12


def test_chi2_logsf_closed_form_matches_scipy():
    from scs_jax._testing import tuning_thresholds

    _chi2_logsf_int = tuning_thresholds._chi2_logsf_int

    x = np.array([0.0, 1e-3, 0.5, 3.0, 30.0, 300.0])
    for k in (1, 2, 3, 4, 7, 60):
        got = _chi2_logsf_int(x, np.full(x.size, k))
        want = np.array([float(scipy.stats.chi2.logsf(v, k)) for v in x])
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-14)
    # Far beyond scipy's underflow: exact for dof 2 (sf = e^(-x/2)), finite for dof 1.
    far = _chi2_logsf_int(np.array([3000.0, 3000.0, np.inf]), np.array([2, 1, 2]))
    assert far[0] == pytest.approx(-1500.0, rel=1e-15)
    assert -1500.0 - 5 < far[1] < -1500.0 and far[2] == -np.inf


def test_analytic_pfa_uses_the_weakest_visible_fault():
    stats = _synthetic(special=False, n_nominal=2000, per_mode=4000)
    pfa, lam = tu.analytic_pfa(stats, 2)
    # λ estimated by moments: within 4 standard errors (var of ncx2 = 2(k + 2λ)).
    for i, (k, true) in enumerate(((1, 4.0), (2, 6.0), (3, 10.0))):
        assert lam[i] == pytest.approx(true, abs=4 * math.sqrt(2 * (k + 2 * true) / 4000))
        assert pfa[i] == pytest.approx(float(optimal_pfa(k, lam[i])), rel=1e-12)
    assert pfa[3] == 0.01  # untested: the default


def test_errors():
    stats = _synthetic(special=False)
    with pytest.raises(ValueError, match="weights must be a non-empty 1-D array"):
        tu.rates(jnp.zeros(4), stats, [])
    with pytest.raises(ValueError, match="stats hold fault mode 1 but weights give only 1"):
        tu.rates(jnp.zeros(4), stats, [1.0])
    with pytest.raises(ValueError, match="stats hold no trials of mode 2"):
        tu.rates(jnp.zeros(4), stats, [1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match="tau must be > 0"):
        tu.rates(jnp.zeros(4), stats, W, tau=0.0)
    with pytest.raises(ValueError, match=r"init P\(FA\) must lie in"):
        tu.tune(stats, W, init=0.9)
    with pytest.raises(ValueError, match="optimizer must be an optax.GradientTransformation"):
        tu.tune(stats, W, optimizer="adam")
    with pytest.raises(ValueError, match="steps must be an int >= 1"):
        tu.tune(stats, W, steps=0)
    with pytest.raises(ValueError, match=r"max_system_pfa must lie in \(0, 1\)"):
        tu.tune(stats, W, max_system_pfa=1.5)
    with pytest.raises(ValueError, match=r"statistic and dof must have shape \[n, n_nodes\]"):
        tu.TrialStats(jnp.zeros((3, 2)), jnp.zeros((3, 3), jnp.int32), jnp.zeros(3, jnp.int32), 1)
    with pytest.raises(ValueError, match=r"dof must lie in \[0, max_dof=1\]"):
        tu.TrialStats(jnp.zeros((3, 2)), jnp.full((3, 2), 2, jnp.int32), jnp.zeros(3, jnp.int32), 1)
    with pytest.raises(ValueError, match="PfaLogits: need 0 < pfa_min < pfa_max < 1"):
        tu.PfaLogits(0.5, 0.1)


def test_gradient_tuner_init_update_jit_and_do_not_recompile():
    """The optax-style pair: jitted init and update give finite states of the right
    shapes, a second update does not recompile, and `tune` is a driver over them (its
    first step's values are one update of its initial θ)."""
    stats = _synthetic(special=False)
    tuner = tu.gradient_tuner(W, max_system_pfa=0.05, bound_z=1.0)
    batch = tu.prepare(stats)
    theta0 = tu.PfaLogits().init(0.01, stats.n_nodes)
    init, update = jax.jit(tuner.init), jax.jit(tuner.update)
    state = init(theta0)
    assert isinstance(state, tu.TunerState) and state.multiplier.shape == ()
    tau = jnp.asarray(0.3)
    state, step = update(state, batch, tau)
    assert isinstance(step, tu.TunerStep) and step.rates.pmd_modes.shape == (2,)
    assert state.theta.shape == (4,) and np.all(np.isfinite(np.asarray(state.theta)))
    assert np.isfinite(float(step.loss)) and float(state.multiplier) >= 0
    size = update._cache_size()
    state, _ = update(state, batch, jnp.asarray(0.2))
    assert update._cache_size() == size
    # Unjitted, the same step as `tune`'s first (untested node 3 left out of both).
    cols = np.array([0, 1, 2])
    kept = tu.TrialStats(stats.statistic[:, cols], stats.dof[:, cols], stats.mode, 3)
    plain = tu.gradient_tuner(W)
    s1, _ = plain.update(plain.init(theta0[cols]), tu.prepare(kept), jnp.asarray(0.5))
    res = tu.tune(stats, W, steps=2, tau=(0.5, 0.05))
    got = res.history["values"][1][cols]
    np.testing.assert_allclose(got, tu.PfaLogits().values(s1.theta), rtol=1e-14)


def test_gradient_tuner_rejects_bad_options_when_made():
    with pytest.raises(ValueError, match="optimizer must be an optax.GradientTransformation"):
        tu.gradient_tuner(W, optimizer="adam")
    with pytest.raises(ValueError, match=r"max_system_pfa must lie in \(0, 1\)"):
        tu.gradient_tuner(W, max_system_pfa=0.0)
    with pytest.raises(ValueError, match="bound_z must be >= 0 and penalty > 0"):
        tu.gradient_tuner(W, penalty=0.0)
    with pytest.raises(ValueError, match="weights must be a non-empty 1-D array"):
        tu.gradient_tuner([])
    with pytest.raises(ValueError, match="c1, c2 must be finite"):
        tu.gradient_tuner(W, c1=-1.0)
    with pytest.raises(ValueError, match="prepare needs a TrialStats"):
        tu.prepare(np.zeros((3, 2)))


# ------------------------------------------------------------- recorded numbers


def _adder_sampler(model):
    """Adder-gains trials (σ 0.05): t % 3 == 0 nominal, 1 an s-sensor bias of 0.15, 2 an
    m-sensor bias of 0.12 (numpy noise seeded by the chunk's first index)."""
    nominal = np.array([1.0, 2.0, 16.0, 8.0, 10.0])

    def sample(keys, index):
        rng = np.random.default_rng(int(index[0]) + 17)
        z = nominal + 0.05 * rng.normal(size=(index.size, 5))
        m = np.where(index % 3 == 0, -1, index % 3 - 1)
        faulty = np.zeros((index.size, model.n_objects), bool)
        for k, (sensor, bias) in enumerate((("s_sensor", 0.15), ("m_sensor", 0.12))):
            z[m == k, model.sensor_names.index(sensor)] += bias
            faulty[m == k, model.object_names.index(sensor)] = True
        return Trials(z, faulty)

    return sample


def _regression_run() -> dict[str, list[float]]:
    """A small fixed-seed run of every tuner and of the evaluation."""
    out = {}
    stats = _synthetic()
    res = tu.tune(stats, W, steps=30)
    out["tune"] = [*res.values, res.history["hard_fom"][-1], res.history["loss"][-1]]
    bounded = tu.tune(
        _synthetic(special=False, n_nominal=2000), W, steps=30, max_system_pfa=0.02, bound_z=1.0
    )
    out["tune_bounded"] = [*bounded.values, bounded.history["calibration_shift"][0]]
    out["coordinate"] = list(tu.coordinate_search(stats, W, init=0.01).values)
    sweep = tu.uniform_sweep(stats, W)
    out["sweep"] = [sweep.best_pfa, sweep.fom[sweep.best_index]]
    out["analytic"] = list(tu.analytic_pfa(stats, 2)[0])
    out["tune_ft"] = list(tu.tune_ft(stats, W, steps=20).values)
    model = adder_gains(0.05)
    mode = np.where(np.arange(900) % 3 == 0, -1, np.arange(900) % 3 - 1)
    sample = _adder_sampler(model)
    train = tu.trial_stats(model, sample, mode, seed=3, chunk_size=256)
    trained = tu.tune(train, [0.5, 0.5], steps=50)
    out["engine_tune"] = list(trained.values)
    kw = dict(weights=[0.5, 0.5], seed=4, chunk_size=256, c1=1.5, level=0.9)
    ev = tu.evaluate(model, sample, mode, test=trained.test, **kw)
    uniform = tu.evaluate(model, sample, mode, test=ChiSquare(0.01), isolate=False, **kw)
    m = ev.metrics
    out["evaluate"] = [*m["fom"], *m["pfa"], *m["pmd"], *m["pmd_modes"]["mode_1"]]
    out["evaluate"] += [*m["correct_isolation_all"], m["mean_suspects"], *uniform.metrics["fom"]]
    out["fom_difference"] = tu.fom_difference(ev, uniform, [0.5, 0.5], c1=1.5, level=0.9)
    return {k: [float(v) for v in vs] for k, vs in out.items()}


# Recorded from the single-file scs_jax/tuning.py of commit 420b715, before it became a
# package, with this file's `_regression_run` (x64, as tests/conftest.py):
#   mkdir /tmp/old && git archive 420b715 | tar -x -C /tmp/old && cd /tmp/old &&
#   /work/main/.venv/bin/python -c "import jax; jax.config.update('jax_enable_x64', True);
#   import sys; sys.path.insert(1, '/work/main/tests'); import test_tuning as t;
#   print(t._regression_run())"
# The package reproduces every value bit for bit (same platform); the tolerance only
# allows for another CPU's last-bit rounding.
RECORDED = {
    "tune": [
        0.06625130970421393,
        0.04197977646957892,
        0.002336845665829048,
        0.010000000000000002,
        0.9228333333333334,
        -0.9196187822596439,
    ],
    "tune_bounded": [
        0.00995840459490243,
        0.002339651995726725,
        0.0012555783770201883,
        0.010000000000000002,
        -0.45795357453243923,
    ],
    "coordinate": [
        0.048610293778083256,
        0.056087548450278954,
        0.005930610597347198,
        0.010000000000000002,
    ],
    "sweep": [0.03487234060579146, 0.9175],
    "analytic": [0.1873534773686073, 0.16823486065561383, 0.12040059207544364, 0.01],
    "tune_ft": [4.452384439972018, 5.761682887693191, 12.47155171519949, 1.0],
    "engine_tune": [
        0.001372166502544155,
        0.012909157722632346,
        0.001147098629043657,
        0.17804668252731423,
        0.22527684623809183,
    ],
    "evaluate": [
        0.73,
        0.7020532862232676,
        0.7579467137767324,
        0.27666666666666667,
        0.2363230777573196,
        0.32100250514757106,
        0.26,
        0.23088124285405465,
        0.28911875714594537,
        0.31666666666666665,
        0.27429685383288527,
        0.3623136992979952,
        0.52,
        0.4864369210895284,
        0.5533835190253183,
        2.3085585585585586,
        0.6799999999999999,
        0.6636507219457061,
        0.6963492780542938,
    ],
    "fom_difference": [0.050000000000000024, 0.021468546583886267, 0.07853145341611378],
}


def test_numbers_recorded_before_the_package():
    got = _regression_run()
    assert got.keys() == RECORDED.keys()
    for key, want in RECORDED.items():
        np.testing.assert_allclose(got[key], want, rtol=1e-12, atol=1e-15, err_msg=key)


# ------------------------------------------------------------------- the spacecraft


def _benchmark():
    spec = importlib.util.spec_from_file_location("bench_tuning", ROOT / "benchmarks" / "tuning.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def quick_report(tmp_path_factory):
    """The benchmark in quick mode (one chunk of 8192 trials per set), run once."""
    out = tmp_path_factory.mktemp("tuning")
    assert _benchmark().main(["--quick", "--out", str(out)]) == 0
    return json.loads((out / "tuning.json").read_text()), out


def test_benchmark_quick_writes_outputs(quick_report):
    report, out = quick_report
    for key in (
        "heldout_fom_uniform",
        "heldout_fom_tuned",
        "heldout_fom_ft",
        "heldout_system_pfa_tuned",
    ):
        v = report[key]
        assert len(v) == 3 and v[1] <= v[0] <= v[2], key
    assert report["tuning_seconds"] > 0
    tuned = report["methods"]["tuned"]["heldout"]
    assert {"correct_isolation_all", "correct_isolation_detected", "pmd_modes"} <= set(tuned)
    assert set(report["methods"]) == {
        "uniform",
        "tuned",
        "analytic",
        "coordinate",
        "ft",
        "tuned_bounded",
        "uniform_bounded",
    }
    assert len(report["unmodeled_pmd"]["tuned"]) == 3
    if importlib.util.find_spec("matplotlib"):
        assert (out / "tuning.png").exists()


def test_spacecraft_tuned_beats_best_uniform_on_heldout(quick_report):
    report, _ = quick_report
    uniform, tuned = report["heldout_fom_uniform"], report["heldout_fom_tuned"]
    gain = report["heldout_fom_gain_tuned_vs_uniform"]
    assert report["setup"]["heldout"]["key_seed"] != report["setup"]["training"]["key_seed"]
    assert gain[1] > 0  # the paired interval of the gain lies above 0
    assert tuned[1] > uniform[2]  # and the two FOM intervals do not overlap
    assert report["tuned_beats_uniform"] is True and "beats" in report["verdict"]
    # The engine's held-out decisions (diagnose) equal the tuning kernels' hard rates on
    # the same trials: the ROC's zero shift is the tuned thresholds themselves.
    roc = report["roc_heldout"]["tuned"]
    k = roc["logit_shift"].index(0.0)
    assert roc["pfa"][k] == pytest.approx(
        report["methods"]["tuned"]["heldout"]["pfa"][0], abs=1e-12
    )
    assert roc["pmd"][k] == pytest.approx(
        report["methods"]["tuned"]["heldout"]["pmd"][0], abs=1e-12
    )


def test_spacecraft_bound_respected_on_heldout(quick_report):
    report, _ = quick_report
    b = report["bound"]
    assert report["setup"]["heldout"]["nominal"] >= 4000  # a moderate size
    assert b["heldout_system_pfa_tuned_bounded"][0] <= b["max_system_pfa"]
    assert b["respected"] is True
    # not met by switching detection off: better than the best bounded uniform P(FA)
    assert b["heldout_fom_tuned_bounded"][1] > b["heldout_fom_uniform_bounded"][2]
