"""scs_jax.stats against scipy (the oracle), finite differences and fixed-seed Monte Carlo."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize
import scipy.special as sp
import scipy.stats as st

from scs_jax.stats import (
    chi2_sf,
    chi2_threshold,
    expected_pmd,
    fom,
    ncx2_cdf,
    noncentrality,
    noncentrality_general,
    optimal_pfa,
)

PFAS = np.logspace(-9, np.log10(0.5), 30)
DOFS = np.arange(1, 61)
LAMS = np.array([0.0, 1e-6, 0.01, 0.3, 1, 2.5, 5, 10, 20, 35, 50, 75, 100, 140, 170, 200])
QUANTILES = np.array([1e-12, 1e-6, 1e-3, 0.05, 0.5, 0.95, 0.999])
# One grid shape (60, 30) for most checks: every new shape compiles again (~1 s per igamma)
P_GRID, K_GRID = np.meshgrid(PFAS, DOFS)


def max_rel_err(actual, desired):
    actual, desired = np.asarray(actual, np.float64), np.asarray(desired, np.float64)
    return np.max(np.abs(actual - desired) / np.abs(desired))


def central_diff(f, x, h):
    return (f(x + h) - f(x - h)) / (2 * h)


def ncx2_exhaustive(x, dof, lam, n_terms=6000):
    """Float64 reference: the whole Poisson mixture with scipy's gammainc, no window."""
    j = np.arange(n_terms)[:, None]
    with np.errstate(divide="ignore"):
        log_terms = sp.xlogy(j, lam / 2) - lam / 2 - sp.gammaln(j + 1)
        log_terms = log_terms + np.log(sp.gammainc(dof / 2 + j, x / 2))
    return np.exp(sp.logsumexp(log_terms, axis=0))


@pytest.fixture(scope="module")
def ncx2_grid():
    """(x, dof, λ) spread over the distributions: engine thresholds plus ncx2 quantiles."""
    points = []
    for dof in DOFS:
        thresholds = st.chi2.isf(PFAS[::3], dof)
        for lam in LAMS:
            if lam > 0:
                quantiles = st.ncx2.ppf(QUANTILES, dof, lam)
            else:
                quantiles = st.chi2.ppf(QUANTILES, dof)
            points += [(x, dof, lam) for x in np.concatenate([thresholds, quantiles])]
    x, dof, lam = map(np.array, zip(*points, strict=True))
    ref = np.where(lam == 0, st.chi2.cdf(x, dof), st.ncx2.cdf(x, dof, np.maximum(lam, 1e-300)))
    return x, dof, lam, ref


# ------------------------------------------------------------------------ chi2_threshold


def test_chi2_threshold_float64_matches_scipy():
    t = chi2_threshold(P_GRID, K_GRID)
    assert max_rel_err(t, st.chi2.isf(P_GRID, K_GRID)) <= 1e-12  # measured 2e-14


def test_chi2_threshold_float64_whole_range():
    p = np.concatenate([np.logspace(-300, -10, 12), np.linspace(0.1, 0.9, 6)])
    p = np.concatenate([p, 1 - np.logspace(-15, -1, 12)])
    p, k = np.meshgrid(p, np.geomspace(1, 1e4, 60))  # (60, 30) like the grid: no new compile
    assert max_rel_err(chi2_threshold(p, k), st.chi2.isf(p, k)) <= 1e-12  # measured 2e-13


def test_chi2_threshold_float32():
    p, k = P_GRID.astype(np.float32), K_GRID.astype(np.float32)
    t = chi2_threshold(p, k)
    assert t.dtype == jnp.float32
    # float32 gammaincc limits it; measured 3e-6 over this grid
    assert max_rel_err(t, st.chi2.isf(p.astype(np.float64), k)) <= 1e-5


def test_dtype_follows_inputs():
    def dtype(f, *args):
        return jax.eval_shape(f, *args).dtype  # traces without compiling

    f32 = np.float32(0.5)
    assert dtype(chi2_threshold, 0.01, 3) == jnp.float64  # Python numbers: the default
    assert dtype(chi2_threshold, f32, 3) == jnp.float32
    assert dtype(chi2_threshold, f32, np.float64(3)) == jnp.float64  # the widest input
    assert dtype(chi2_sf, f32, 3) == jnp.float32
    assert dtype(ncx2_cdf, f32, 3, 1.0) == jnp.float32
    assert dtype(expected_pmd, f32, 3, 1.0) == jnp.float32
    assert dtype(optimal_pfa, 3, f32) == jnp.float32
    assert dtype(fom, f32, 0.2) == jnp.float32
    sigmas = np.ones(3, np.float32)
    assert dtype(noncentrality, sigmas, 0, 1.0) == jnp.float32
    assert dtype(noncentrality_general, np.ones((3, 1), np.float32), sigmas, 0, 1.0) == jnp.float32


def test_broadcasting():
    assert chi2_threshold(PFAS[None, :], DOFS[:, None]).shape == (60, 30)
    assert jax.eval_shape(chi2_threshold, 0.01, DOFS).shape == (60,)
    with pytest.raises(ValueError, match="pfa, dof must broadcast"):
        chi2_threshold(PFAS, DOFS)


# ----------------------------------------------------------------------------- chi2_sf


def test_chi2_sf_matches_scipy():
    x, k = np.meshgrid(np.geomspace(1e-8, 300, 30), DOFS)
    ref = st.chi2.sf(x, k)
    ok = ref >= 1e-300
    assert max_rel_err(chi2_sf(x, k)[ok], ref[ok]) <= 1e-12


def test_chi2_sf_edges():
    assert [chi2_sf(x, 3) for x in (-1.0, 0.0, np.inf)] == [1, 1, 0]
    t = chi2_threshold(P_GRID, K_GRID)
    np.testing.assert_allclose(chi2_sf(t, K_GRID), P_GRID, rtol=1e-12)


# ---------------------------------------------------------------------------- ncx2_cdf


def test_ncx2_cdf_float64_matches_scipy(ncx2_grid):
    x, dof, lam, ref = ncx2_grid
    rel = np.abs(ncx2_cdf(x, dof, lam) - ref) / ref
    assert rel[ref >= 1e-300].max() <= 1e-10  # measured 4e-13
    assert rel[lam == 0].max() <= 1e-13  # λ = 0: the central CDF


def test_ncx2_cdf_large_lam_matches_exhaustive_sum():
    # scipy's ncx2 loses digits in the far lower tail at these λ: sum every term instead
    points = [
        (x, dof, lam)
        for dof in (1, 3, 12, 50)
        for lam in (300.0, 500.0, 700.0, 1000.0)
        for x in np.concatenate([st.chi2.isf(PFAS[::5], dof), st.ncx2.ppf(QUANTILES, dof, lam)])
    ]
    x, dof, lam = map(np.array, zip(*points, strict=True))
    ref = ncx2_exhaustive(x, dof, lam)
    ok = ref >= 1e-300
    rel = np.abs(ncx2_cdf(x[ok], dof[ok], lam[ok]) - ref[ok]) / ref[ok]
    assert rel[lam[ok] <= 700].max() <= 1e-11  # measured 1e-12
    assert rel.max() <= 1e-8  # λ = 1000: the window starts to truncate the bulk (4e-9)


def test_ncx2_cdf_float32(ncx2_grid):
    x, dof, lam, _ = ncx2_grid
    x, dof, lam = (a.astype(np.float32) for a in (x, dof, lam))
    x64, lam64 = x.astype(np.float64), lam.astype(np.float64)
    ref = np.where(
        lam == 0, st.chi2.cdf(x64, dof), st.ncx2.cdf(x64, dof, np.maximum(lam64, 1e-300))
    )
    ok = ref >= 1e-30  # float32 underflows below ~1e-38
    out = ncx2_cdf(x[ok], dof[ok], lam[ok])
    assert out.dtype == jnp.float32
    assert max_rel_err(out, ref[ok]) <= 3e-4  # measured 8e-5


def test_ncx2_cdf_edges():
    assert [ncx2_cdf(x, 3, 5.0) for x in (-1.0, 0.0, np.inf)] == [0, 0, 1]
    assert ncx2_cdf(10.0, 3, np.inf) == 0


# ------------------------------------------------------------------------- derivatives


@pytest.mark.parametrize(("pfa", "dof"), [(1e-6, 1), (1e-3, 3), (0.05, 10), (0.3, 40), (0.8, 5)])
def test_chi2_threshold_grad_matches_finite_difference(pfa, dof):
    grad = jax.grad(chi2_threshold)(pfa, dof)
    fd = central_diff(lambda p: chi2_threshold(p, dof), pfa, 1e-5 * pfa)
    np.testing.assert_allclose(grad, fd, rtol=1e-6)
    np.testing.assert_allclose(grad, -1 / st.chi2.pdf(st.chi2.isf(pfa, dof), dof), rtol=1e-10)


@pytest.mark.parametrize(
    ("x", "dof", "lam"), [(0.5, 1, 0.0), (3.0, 2, 0.0), (10.0, 3, 20.0), (40.0, 30, 100.0)]
)
def test_ncx2_cdf_grads_match_finite_difference(x, dof, lam):
    gx, gl = jax.grad(ncx2_cdf, (0, 2))(x, dof, lam)
    np.testing.assert_allclose(gx, central_diff(lambda t: ncx2_cdf(t, dof, lam), x, 1e-5), 1e-6)
    # dF/dλ = −χ²pdf(x | dof + 2, λ); at λ = 0 only a one-sided difference exists
    if lam > 0:
        fd_lam = central_diff(lambda m: ncx2_cdf(x, dof, m), lam, 1e-6)
    else:
        fd_lam = (ncx2_cdf(x, dof, 1e-6) - ncx2_cdf(x, dof, 0.0)) / 1e-6
        np.testing.assert_allclose(gl, -st.chi2.pdf(x, dof + 2), rtol=1e-12)
    np.testing.assert_allclose(gl, fd_lam, rtol=1e-5)


@pytest.mark.parametrize(
    ("pfa", "dof", "lam"), [(1e-4, 1.5, 30.0), (0.01, 2.0, 10.0), (0.1, 20.0, 5.0), (0.7, 4.0, 1.0)]
)
def test_expected_pmd_grads_match_finite_difference(pfa, dof, lam):
    # a real dof: its gradient runs through both chi2_threshold's and ncx2_cdf's dof rules
    g_pfa, g_dof, g_lam = jax.grad(expected_pmd, (0, 1, 2))(pfa, dof, lam)
    fd_pfa = central_diff(lambda p: expected_pmd(p, dof, lam), pfa, 1e-5 * pfa)
    np.testing.assert_allclose(g_pfa, fd_pfa, rtol=1e-5)
    np.testing.assert_allclose(
        g_dof, central_diff(lambda k: expected_pmd(pfa, k, lam), dof, 1e-5), rtol=1e-5
    )
    np.testing.assert_allclose(
        g_lam, central_diff(lambda m: expected_pmd(pfa, dof, m), lam, 1e-5), rtol=1e-5
    )
    assert g_pfa < 0


# ------------------------------------------------------------------------ noncentrality


def node_statistic(z, sigmas):
    """D = Σ w_i (z_i − x̂)² at a same-quantity node (SPEC §1), with NumPy."""
    w = 1 / sigmas**2
    x_hat = (z * w).sum(-1, keepdims=True) / w.sum()
    return ((z - x_hat) ** 2 * w).sum(-1)


def test_noncentrality_monte_carlo():
    sigmas, j, bias = np.array([1.0, 2.0, 0.5, 1.5]), 1, 6.0
    lam = float(noncentrality(sigmas, j, bias))
    rng = np.random.default_rng(0)
    n = 200_000
    z = 7.0 + rng.normal(size=(n, 4)) * sigmas
    z[:, j] += bias
    d = node_statistic(z, sigmas)
    dof = 3
    standard_error = np.sqrt(2 * (dof + 2 * lam) / n)  # sd of ncx2 is √(2(dof + 2λ))
    assert abs(d.mean() - (dof + lam)) < 4 * standard_error  # 4 SE = 0.057: 0.5 % of 11.6
    assert st.kstest(d[:20_000], st.ncx2(dof, lam).cdf).pvalue > 0.01


@pytest.mark.parametrize("m", [2, 3, 5, 8])
def test_noncentrality_equal_sigmas_is_sturza(m):
    sigma, bias = 0.7, 2.3
    expected = (bias / sigma) ** 2 * (m - 1) / m  # Eq. A.23
    for j in range(m):
        np.testing.assert_allclose(noncentrality(np.full(m, sigma), j, bias), expected, rtol=1e-14)


def test_noncentrality_closed_form():
    sigmas = np.array([0.3, 1.0, 2.0, 0.8])
    w = 1 / sigmas**2
    for j in range(4):
        expected = 1.7**2 * w[j] * (1 - w[j] / w.sum())
        np.testing.assert_allclose(noncentrality(sigmas, j, 1.7), expected, rtol=1e-14)
        np.testing.assert_allclose(
            noncentrality_general(np.ones((4, 1)), sigmas, j, 1.7), expected, rtol=1e-13
        )


def test_noncentrality_general_matches_projection():
    rng = np.random.default_rng(1)
    h, sigmas = rng.normal(size=(6, 2)), rng.uniform(0.5, 2, 6)
    w = np.diag(1 / sigmas**2)
    s = np.eye(6) - h @ np.linalg.solve(h.T @ w @ h, h.T @ w)
    expected = 1.3**2 * (s.T @ w @ s).diagonal()
    got = [noncentrality_general(h, sigmas, j, 1.3) for j in range(6)]
    np.testing.assert_allclose(got, expected, rtol=1e-12)
    np.testing.assert_allclose(expected, 1.3**2 * (w @ s).diagonal(), rtol=1e-12)


@pytest.mark.parametrize(
    ("sigmas", "j", "expected"),
    [
        ([0.0, 1.0, 2.0], 0, 4 * (1 + 1 / 4)),  # j exact: b² Σ_{i≠j} w_i
        ([0.0, 1.0, 2.0], 2, 4 / 4),  # another exact: b² w_j
        ([0.0, 0.0, 2.0], 2, 4 / 4),  # two others exact: still b² w_j
        ([0.0, 0.0, 2.0], 0, np.inf),  # j and another exact
    ],
)
def test_noncentrality_exact_values(sigmas, j, expected):
    lam = noncentrality(np.array(sigmas), j, 2.0)
    np.testing.assert_allclose(lam, expected, rtol=1e-14)
    small = np.where(np.array(sigmas) == 0, 1e-7, sigmas)
    if np.isfinite(expected):
        np.testing.assert_allclose(noncentrality(small, j, 2.0), expected, rtol=1e-6)
    else:
        assert noncentrality(small, j, 2.0) > 1e12
    assert noncentrality(np.array(sigmas), j, 0.0) == 0
    grads = jax.grad(lambda s: noncentrality(s, j, 2.0))(jnp.array(sigmas))
    assert np.isfinite(grads).all()


def test_noncentrality_single_value_is_zero():
    assert noncentrality(np.array([1.0]), 0, 5.0) == 0
    assert noncentrality(np.array([0.0]), 0, 5.0) == 0


def test_parity_statistic_is_chi2_with_m_minus_n_dof():
    rng = np.random.default_rng(2)
    m, n, trials = 6, 2, 5000
    h, sigmas = rng.normal(size=(m, n)), rng.uniform(0.5, 2.0, m)
    w = np.diag(1 / sigmas**2)
    s = np.eye(m) - h @ np.linalg.solve(h.T @ w @ h, h.T @ w)  # I − H H_inv (Eqs. 2.3–2.7)
    z = rng.normal(size=(trials, n)) @ h.T + rng.normal(size=(trials, m)) * sigmas
    f = z @ s.T
    d = np.einsum("ti,ij,tj->t", f, w, f)  # Eq. 2.8
    assert st.kstest(d, st.chi2(m - n).cdf).pvalue > 0.01
    j, bias = 3, 2.5
    z[:, j] += bias
    f = z @ s.T
    d = np.einsum("ti,ij,tj->t", f, w, f)
    lam = float(noncentrality_general(h, sigmas, j, bias))
    assert st.kstest(d, st.ncx2(m - n, lam).cdf).pvalue > 0.01


# ---------------------------------------------------------------- performance and FOM


def test_expected_pmd_matches_scipy():
    for lam in (0.5, 10.0, 80.0, 200.0):
        ref = st.ncx2.cdf(st.chi2.isf(P_GRID, K_GRID), K_GRID, lam)
        ok = ref >= 1e-300
        assert max_rel_err(expected_pmd(P_GRID, K_GRID, lam)[ok], ref[ok]) <= 1e-10
    np.testing.assert_allclose(expected_pmd(P_GRID, K_GRID, 0.0), 1 - P_GRID, rtol=1e-12)


def test_fom_by_hand():
    np.testing.assert_allclose(fom(0.02, 0.04), 1 - 0.06 / 2, rtol=1e-15)
    np.testing.assert_allclose(fom(0.02, 0.04, 3.0, 1.0), 1 - (0.06 + 0.04) / 4, rtol=1e-15)
    np.testing.assert_allclose(fom(np.array([0.0, 1.0]), 0.0, 1, 0), [1.0, 0.0])


def brute_force_optimal_pfa(dof, lam, c1, c2):
    def loss(u):
        pfa = np.exp(u)
        return (c1 * pfa + c2 * st.ncx2.cdf(st.chi2.isf(pfa, dof), dof, lam)) / (c1 + c2)

    grid = np.linspace(np.log(1e-12), np.log(0.5), 400)
    best = np.argmin([loss(u) for u in grid])
    lo, hi = grid[max(best - 1, 0)], grid[min(best + 1, len(grid) - 1)]
    res = scipy.optimize.minimize_scalar(
        loss, bounds=(lo, hi), method="bounded", options={"xatol": 1e-10}
    )
    u = min(grid[best], res.x, key=loss)
    return np.exp(u), 1 - loss(u)


@pytest.mark.parametrize(
    ("dof", "lam", "c1", "c2"),
    [
        (1, 5.0, 1, 1),
        (2, 10.0, 1, 1),
        (2, 30.0, 1, 1),
        (5, 20.0, 1, 1),
        (20, 60.0, 1, 1),
        (3, 15.0, 2, 1),
        (3, 15.0, 1, 4),
        (10, 150.0, 1, 1),
    ],
)
def test_optimal_pfa_matches_brute_force(dof, lam, c1, c2):
    pfa = float(optimal_pfa(dof, lam, c1, c2))
    ours = float(fom(pfa, expected_pmd(pfa, dof, lam), c1, c2))
    brute_pfa, brute_fom = brute_force_optimal_pfa(dof, lam, c1, c2)
    assert ours >= brute_fom - 1e-9
    np.testing.assert_allclose(pfa, brute_pfa, rtol=1e-3)


def test_optimal_pfa_boundaries():
    np.testing.assert_allclose(optimal_pfa(3, 0.0), 1e-12)  # tie: every pfa gives FOM 1/2
    np.testing.assert_allclose(optimal_pfa(3, 0.0, 1.0, 2.0), 0.5)
    np.testing.assert_allclose(optimal_pfa(3, 10.0, 1.0, 0.0), 1e-12)
    np.testing.assert_allclose(optimal_pfa(3, 10.0, 0.0, 1.0), 0.5)
    np.testing.assert_allclose(optimal_pfa(1, 5000.0), 1e-12)  # fault too large to miss
    np.testing.assert_allclose(optimal_pfa(1, np.inf), 1e-12)


# ------------------------------------------------------------------------ transforms


def test_jit_vmap_over_traced_dof_without_retracing():
    @jax.jit
    @eqx.debug.assert_max_traces(max_traces=1)
    def thresholds(pfa, dofs):
        return jax.vmap(chi2_threshold, in_axes=(None, 0))(pfa, dofs)

    np.testing.assert_allclose(thresholds(0.01, DOFS), st.chi2.isf(0.01, DOFS), rtol=1e-12)
    np.testing.assert_allclose(thresholds(0.02, DOFS + 1), st.chi2.isf(0.02, DOFS + 1), rtol=1e-12)


def test_jit_grad_vmap_of_expected_pmd_and_optimal_pfa():
    @jax.jit
    @eqx.debug.assert_max_traces(max_traces=1)
    def pmd_and_slope(pfa, dof, lam):
        return expected_pmd(pfa, dof, lam), jax.vmap(jax.grad(expected_pmd))(pfa, dof, lam)

    pfa, dof, lam = jnp.array([1e-3, 1e-2]), jnp.array([2, 3]), jnp.array([10.0, 20.0])
    for scale in (1.0, 2.0):
        pmd, slope = pmd_and_slope(pfa * scale, dof, lam)
        np.testing.assert_allclose(pmd, st.ncx2.cdf(st.chi2.isf(pfa * scale, dof), dof, lam))
        assert np.all(slope < 0)

    @jax.jit
    @eqx.debug.assert_max_traces(max_traces=1)
    def best(dof, lam):
        return optimal_pfa(dof, lam)

    eager = [optimal_pfa(2, 10.0), optimal_pfa(3, 20.0)]
    np.testing.assert_allclose(best(dof, lam), eager, rtol=1e-12)
    best(dof + 1, lam)


def test_noncentrality_under_vmap_over_j():
    sigmas = jnp.array([0.0, 1.0, 2.0])
    lam = jax.jit(jax.vmap(noncentrality, in_axes=(None, 0, None)))(sigmas, jnp.arange(3), 2.0)
    np.testing.assert_allclose(lam, [5.0, 4.0, 1.0])
    h = jnp.ones((3, 1))
    lam = jax.jit(jax.vmap(noncentrality_general, in_axes=(None, None, 0, None)))(
        h, sigmas + 1, jnp.arange(3), 2.0
    )
    np.testing.assert_allclose(lam, [noncentrality(sigmas + 1, j, 2.0) for j in range(3)])


# ------------------------------------------------------------------------ validation

BAD_VALUES = [
    (chi2_threshold, (1.5, 3), "pfa"),
    (chi2_threshold, (0.0, 3), "pfa"),
    (chi2_threshold, (np.nan, 3), "pfa"),
    (chi2_threshold, (0.01, 0), "dof"),
    (chi2_sf, (1.0, 0.5), "dof"),
    (ncx2_cdf, (1.0, 3, -1.0), "lam"),
    (ncx2_cdf, (1.0, 0, 1.0), "dof"),
    (expected_pmd, (1.0, 3, 1.0), "pfa"),
    (expected_pmd, (0.1, 3, -2.0), "lam"),
    (expected_pmd, (0.1, 0.0, 2.0), "dof"),
    (fom, (1.2, 0.1), "pfa"),
    (fom, (0.1, -0.1), "pmd"),
    (fom, (0.1, 0.1, -1.0, 1.0), "c1"),
    (fom, (0.1, 0.1, 0.0, 0.0), "c1 and c2"),
    (optimal_pfa, (0, 10.0), "dof"),
    (optimal_pfa, (3, -10.0), "lam"),
    (optimal_pfa, (3, 10.0, 1.0, -1.0), "c2"),
    (noncentrality, (np.array([1.0, -1.0]), 0, 1.0), "sigmas"),
    (noncentrality, (np.array([1.0, np.inf]), 0, 1.0), "sigmas"),
    (noncentrality, (np.array([1.0, 1.0]), 0, np.nan), "bias"),
    (noncentrality_general, (np.ones((2, 1)), np.array([1.0, 0.0]), 0, 1.0), "sigmas"),
]

BAD_SHAPES = [
    (noncentrality, (np.array([1.0, 1.0]), 2, 1.0), "j"),
    (noncentrality, (np.array([1.0, 1.0]), -1, 1.0), "j"),
    (noncentrality, (np.array([1.0, 1.0]), 1.0, 1.0), "j"),
    (noncentrality, (np.ones((2, 2)), 0, 1.0), "sigmas"),
    (noncentrality_general, (np.ones((3, 1)), np.ones(2), 0, 1.0), "sigmas"),
    (noncentrality_general, (np.ones(3), np.ones(3), 0, 1.0), "H"),
    (noncentrality_general, (np.ones((3, 2)), np.ones(3), 0, 1.0), "H must have full"),
    (noncentrality_general, (np.ones((3, 1)), np.ones(3), 3, 1.0), "j"),
]


@pytest.mark.parametrize(("f", "args", "name"), BAD_VALUES + BAD_SHAPES)
def test_bad_input_raises_naming_the_argument(f, args, name):
    with pytest.raises(ValueError, match=name):
        f(*args)


@pytest.mark.parametrize(("f", "args"), [(f, args) for f, args, _ in BAD_VALUES])
def test_bad_values_are_not_checked_when_traced(f, args):
    jax.jit(f).lower(*args)  # traces every argument, as a jitted call does; skips the compile
