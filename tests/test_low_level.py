"""Low-level FDI on redundant sensors (scs_jax.low_level; thesis §3.1.2, Fig. 9, App. A).

Oracles: a plain NumPy WLS / leave-one-out per trial with scipy thresholds; Monte Carlo
rates (fixed seeds, 200,000 float64 trials) against the nominal P(FA) and against Eq. 3.3
evaluated by scipy; λ by hand (Eq. A.23) and from the parity projection S (Eq. 2.7).
Monte Carlo tolerances are 4 binomial standard errors, sqrt(p (1 − p) / n).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import optimize, stats

from scs_jax._testing import low_level
from scs_jax.low_level import expected_detection, expected_lambda, redundant_check

N_MC = 200_000
SIGMAS = {
    "triplex_equal": np.array([0.5, 0.5, 0.5]),
    "triplex_unequal": np.array([0.3, 0.5, 1.1]),
    "quadruplex_equal": np.array([0.5, 0.5, 0.5, 0.5]),
    "quadruplex_unequal": np.array([0.3, 0.5, 0.8, 1.4]),
}


def _wls(z, s):
    w = 1 / s**2
    x = np.sum(w * z) / np.sum(w)
    return x, 1 / np.sum(w), float(np.sum(w * (z - x) ** 2))


def _reference(z, sigma, pfa, isolate_pfa):
    """The documented decision for one trial, in plain NumPy and scipy."""
    ok = ~np.isnan(z)
    idx = np.flatnonzero(ok)
    x, v, d = _wls(z[ok], sigma[ok]) if idx.size else (np.nan, np.inf, 0.0)
    dof = max(idx.size - 1, 0)
    t = stats.chi2.isf(pfa, dof) if dof else np.inf
    reject = dof >= 1 and d > t
    best, best_score, fused = -1, -np.inf, (x, v)
    if reject and idx.size >= 3:
        for j in idx:
            rest = idx[idx != j]
            xj, vj, dj = _wls(z[rest], sigma[rest])
            score = abs(z[j] - xj) / np.sqrt(sigma[j] ** 2 + vj)
            if dj <= stats.chi2.isf(isolate_pfa, rest.size - 1) and score > best_score:
                best, best_score, fused = j, score, (xj, vj)
    return d, dof, t, reject, best, *fused, reject and best < 0


def _se(p, n=N_MC):
    return np.sqrt(p * (1 - p) / n)


@pytest.mark.parametrize("isolate_pfa", [None, 0.005])
def test_low_level_matches_numpy_wls_per_trial(isolate_pfa):
    rng = np.random.default_rng(1)
    sigma = SIGMAS["quadruplex_unequal"]
    b, m = 300, sigma.size
    z = 2.0 + rng.normal(size=(b, m)) * sigma
    faulty = rng.random(b) < 0.5  # half the trials: a bias of 0–8 σ on one random sensor
    rows, cols = np.flatnonzero(faulty), rng.integers(0, m, faulty.sum())
    z[rows, cols] += rng.uniform(-8, 8, rows.size) * sigma[cols]
    z[:10, :2] += np.array([10.0, -10.0]) * sigma[:2]  # two faults: not one sensor's doing
    z[rng.random((b, m)) < 0.1] = np.nan
    got = redundant_check(z, sigma, 0.05, isolate_pfa=isolate_pfa)
    iso = 0.05 if isolate_pfa is None else isolate_pfa
    want = list(zip(*(_reference(z[i], sigma, 0.05, iso) for i in range(b)), strict=True))
    for name, ref in zip(low_level.LowLevel._fields, want, strict=True):
        np.testing.assert_allclose(np.asarray(getattr(got, name)), np.array(ref), rtol=1e-12)
    assert 0 < np.sum(got.isolated >= 0) < np.sum(got.reject)  # both outcomes exercised


@pytest.mark.parametrize("name", list(SIGMAS))
def test_low_level_pfa_matches_nominal(name):
    sigma, pfa = SIGMAS[name], 0.05
    z = 7.0 + np.random.default_rng(2).normal(size=(N_MC, sigma.size)) * sigma
    rate = np.mean(np.asarray(redundant_check(z, sigma, pfa).reject))
    assert abs(rate - pfa) < 4 * _se(pfa), (rate, pfa)


@pytest.mark.parametrize("name, j", [(n, 1) for n in SIGMAS])
def test_low_level_pmd_matches_eq_3_3(name, j):
    sigma, pfa = SIGMAS[name], 0.01
    m, w = sigma.size, 1 / sigma**2
    t = stats.chi2.isf(pfa, m - 1)
    lam = optimize.brentq(lambda x: stats.ncx2.cdf(t, m - 1, x) - 0.35, 1e-6, 100)
    bias = np.sqrt(lam / (w[j] * (1 - w[j] / w.sum())))  # Eq. A.20 solved for b
    pmd = float(expected_detection(sigma, j, bias, pfa))
    np.testing.assert_allclose(pmd, 0.35, rtol=1e-10)
    z = np.random.default_rng(3).normal(size=(N_MC, m)) * sigma
    z[:, j] += bias
    miss = 1 - np.mean(np.asarray(redundant_check(z, sigma, pfa).reject))
    assert abs(miss - pmd) < 4 * _se(pmd), (miss, pmd)


@pytest.mark.parametrize("name", list(SIGMAS))
def test_low_level_lambda_matches_eq_a23_and_parity_projection(name):
    sigma, b = SIGMAS[name], 0.7
    m = sigma.size
    h = np.ones((m, 1))
    wh = h / sigma[:, None]  # whitened geometry W^½ H
    s_white = np.eye(m) - wh @ np.linalg.solve(wh.T @ wh, wh.T)
    wt = (h / sigma[:, None] ** 2).T  # Hᵀ W
    s = np.eye(m) - h @ np.linalg.solve(wt @ h, wt)  # S = I − H (Hᵀ W H)⁻¹ Hᵀ W (Eq. 2.7)
    for j in range(m):
        lam = float(expected_lambda(sigma, j, b))
        np.testing.assert_allclose(lam, b**2 * s_white[j, j] / sigma[j] ** 2, rtol=1e-12)
        mu = s[:, j] * b  # residual means of a bias on j (Eqs. A.17, A.18), then Eq. A.5
        np.testing.assert_allclose(lam, np.sum((mu / sigma) ** 2), rtol=1e-12)
        if np.all(sigma == sigma[0]):
            np.testing.assert_allclose(lam, b**2 * (m - 1) / (m * sigma[0] ** 2), rtol=1e-12)


def test_low_level_isolates_large_bias():
    sigma, pfa, n = SIGMAS["quadruplex_unequal"], 0.01, N_MC
    rng = np.random.default_rng(4)
    z = rng.normal(size=(n, sigma.size)) * sigma
    j = rng.integers(0, sigma.size, n)
    z[np.arange(n), j] += 25 * sigma[j]
    r = jax.tree.map(np.asarray, redundant_check(z, sigma, pfa, isolate_pfa=1e-3))
    assert r.reject.all()
    correct = np.mean(r.isolated == j)
    assert correct > 1 - 1e-3 - 4 * _se(1e-3, n), correct  # the others pass at 1 − 1e-3
    hit = r.isolated == j
    rest = np.arange(sigma.size)[None, :] != j[:, None]
    w = np.where(rest, 1 / sigma**2, 0)
    fused = (np.sum(w * z, 1) / np.sum(w, 1))[hit]
    np.testing.assert_allclose(r.fused[hit], fused, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(r.fused_var[hit], (1 / np.sum(w, 1))[hit], rtol=1e-12)
    assert not np.any(r.suspect_set & (r.isolated >= 0))


def test_low_level_duplex_cannot_isolate():
    sigma = np.array([0.2, 0.4])
    z = np.random.default_rng(5).normal(size=(N_MC, 2)) * sigma
    z[:, 1] += 2.0
    r = redundant_check(z, sigma, 0.05)
    assert np.mean(np.asarray(r.reject)) > 0.99
    assert bool(jnp.all(r.isolated == -1)) and bool(jnp.all(r.suspect_set == r.reject))
    w = 1 / sigma**2
    np.testing.assert_allclose(r.fused, z @ w / w.sum(), rtol=1e-12)


def test_low_level_common_cause_marks_set_suspect():
    # Two sensors off in opposite directions: no single removal leaves a consistent set.
    z = np.array([[0.0, 10.0, -10.0]])
    r = redundant_check(z, np.ones(3), 0.01)
    assert bool(r.reject[0]) and int(r.isolated[0]) == -1 and bool(r.suspect_set[0])
    np.testing.assert_allclose(r.fused, [0.0], atol=1e-15)
    np.testing.assert_allclose(r.fused_var, [1 / 3], rtol=1e-15)


def test_low_level_several_explain_picks_largest_normalized_residual():
    # pfa 0.2: T(dof 2) = 3.22, T(dof 1) = 1.64. Pairs {1,2} (1.445) and {0,1} (1.125)
    # pass, so sensors 0 and 2 both explain; r_0 = 2.35/√1.5 < r_2 = 2.45/√1.5.
    r = redundant_check(np.array([[0.0, 1.5, 3.2]]), np.ones(3), 0.2)
    assert bool(r.reject[0]) and int(r.isolated[0]) == 2
    np.testing.assert_allclose([r.fused[0], r.fused_var[0]], [0.75, 0.5], rtol=1e-15)


def test_low_level_nan_reduces_dof_only_in_its_trial():
    sigma = SIGMAS["quadruplex_unequal"]
    clean = np.random.default_rng(6).normal(size=(4, 4)) * sigma
    clean[1, 3] += 5.0
    z = clean.copy()
    z[0, 2] = np.nan
    z[2] = np.nan
    z[3, 1:] = np.nan
    r = redundant_check(z, sigma, 0.05)
    np.testing.assert_array_equal(r.dof, [2, 3, 0, 0])
    keep = [0, 1, 3]
    sub = redundant_check(z[:1, keep], sigma[keep], 0.05)
    for name in low_level.LowLevel._fields[:4] + ("fused", "fused_var"):
        np.testing.assert_allclose(getattr(r, name)[0], getattr(sub, name)[0], rtol=1e-14)
    unaffected = redundant_check(clean, sigma, 0.05)
    for name in low_level.LowLevel._fields:
        np.testing.assert_array_equal(getattr(r, name)[1], getattr(unaffected, name)[1])
    assert int(r.isolated[1]) == 3
    assert np.isnan(r.fused[2]) and r.fused_var[2] == np.inf and not bool(r.reject[2])
    np.testing.assert_allclose([r.fused[3], r.fused_var[3]], [z[3, 0], sigma[0] ** 2])
    assert bool(jnp.all(jnp.isfinite(r.statistic)))


def test_low_level_jit_float32_and_no_recompile():
    sigma = SIGMAS["quadruplex_unequal"]
    z = np.random.default_rng(7).normal(size=(300, 4)) * sigma
    z[::3, 0] += 9.0 * sigma[0]
    eager = redundant_check(z, sigma, 0.05)
    jitted = jax.jit(redundant_check)(z, sigma, 0.05)
    for a, b in zip(eager, jitted, strict=True):
        np.testing.assert_array_equal(a, b)
    before = low_level._batch._cache_size()
    redundant_check(z, sigma, 0.01, isolate_pfa=0.001)
    assert low_level._batch._cache_size() == before
    f32 = redundant_check(z.astype(np.float32), sigma.astype(np.float32), 0.05)
    assert f32.fused.dtype == jnp.float32 and f32.statistic.dtype == jnp.float32
    np.testing.assert_allclose(f32.fused, eager.fused, rtol=1e-5)
    np.testing.assert_array_equal(f32.isolated, eager.isolated)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"sigma": np.ones((3, 1))}, r"sigma must be a 1-D array \[m\]; got shape \(3, 1\)"),
        ({"sigma": np.array([1.0, 0.0, 1.0])}, "sigma must be finite and positive; got 0.0"),
        ({"sigma": np.array([1.0, np.nan, 1.0])}, "sigma must be finite and positive; got nan"),
        ({"sigma": np.ones(1), "readings": np.ones((2, 1))}, "at least 2 redundant sensors"),
        ({"readings": np.ones(3)}, r"readings must have shape \[B, m\] with m = len\(sigma\) = 3"),
        ({"readings": np.ones((2, 4))}, r"len\(sigma\) = 3; got shape \(2, 4\)"),
        ({"pfa": 0.0}, r"pfa must lie in \(0, 1\); got 0.0"),
        ({"pfa": 1.5}, r"pfa must lie in \(0, 1\); got 1.5"),
        ({"pfa": np.array([0.1, 0.2])}, r"pfa must be a scalar; got shape \(2,\)"),
        ({"isolate_pfa": 1.0}, r"isolate_pfa must lie in \(0, 1\); got 1.0"),
    ],
)
def test_low_level_bad_input(kwargs, match):
    args = {"readings": np.zeros((2, 3)), "sigma": np.ones(3), "pfa": 0.05} | kwargs
    iso = args.pop("isolate_pfa", None)
    with pytest.raises(ValueError, match=match):
        redundant_check(args["readings"], args["sigma"], args["pfa"], isolate_pfa=iso)


def test_low_level_expected_bad_input():
    with pytest.raises(ValueError, match="at least 2 redundant sensors"):
        expected_lambda(np.ones(1), 0, 1.0)
    with pytest.raises(ValueError, match="sigma must be finite and positive"):
        expected_detection(np.array([1.0, 0.0]), 0, 1.0, 0.05)
    with pytest.raises(ValueError, match=r"j must index one of the 3 values"):
        expected_lambda(np.ones(3), 3, 1.0)
    with pytest.raises(ValueError, match=r"pfa must lie in \(0, 1\)"):
        expected_detection(np.ones(3), 0, 1.0, 0.0)
