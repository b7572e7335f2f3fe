"""Chi-square statistics of the SCS consistency test (Rossi 2012, §2.1.2, §3.2–3.3, App. A).

JAX ships no chi-square quantile and no noncentral chi-square, so both are built here.
Every function is pure and works under `jit`, `vmap` and `grad`, in float32 and float64:
the computation follows the floating dtype of the inputs (Python numbers take the default
float dtype). Array arguments broadcast against each other like NumPy arrays.

Arguments are validated (`ValueError` naming the argument) when they are concrete; traced
values are not checked, so the same calls work inside transformations.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_derivatives import SymbolicZero
from jax.scipy.special import gammainc, gammaincc, gammaln, logsumexp, ndtri, xlogy

from ._validation import check as _check
from ._validation import check_costs as _check_costs
from ._validation import check_dof as _check_dof
from ._validation import check_index as _check_index
from ._validation import check_lam as _check_lam
from ._validation import check_pfa as _check_pfa
from ._validation import concrete as _concrete
from ._validation import result_dtype as _dtype

__all__ = [
    "chi2_sf",
    "chi2_threshold",
    "expected_pmd",
    "fom",
    "ncx2_cdf",
    "noncentrality",
    "noncentrality_general",
    "optimal_pfa",
]

_HALLEY_STEPS = 6  # 3 already reach 1e-13 from the initial guesses below; the rest is margin
_N_TERMS = 256  # Poisson-mixture terms kept, in a window around the dominant one
_BISECTIONS = 64  # halves the threshold bracket of `optimal_pfa` to below float64 resolution
_PFA_MIN, _PFA_MAX = 1e-12, 0.5  # search range of `optimal_pfa`
_LOG_TINY = -1e4  # stands in for log 0 where a tangent must stay finite


# ---------------------------------------------------------------------------- validation


def _broadcast(dtype, **named) -> list[jax.Array]:
    """Named arguments as `dtype` arrays of one broadcast shape (explicit, so no rank promotion)."""
    shapes = [np.shape(v) for v in named.values()]
    try:
        shape = np.broadcast_shapes(*shapes)
    except ValueError:
        got = ", ".join(f"{n} {s}" for n, s in zip(named, shapes, strict=True))
        raise ValueError(f"{', '.join(named)} must broadcast together; got shapes {got}") from None
    return [jnp.broadcast_to(jnp.asarray(v, dtype), shape) for v in named.values()]


# ---------------------------------------------------------------------- central chi-square


def _chi2_log_pdf(x, k):
    a, y = k / 2, x / 2
    return (a - 1) * jnp.log(y) - y - gammaln(a) - math.log(2)


def _chi2_sf_scalar(x, k):
    inside = (x > 0) & (x < jnp.inf)
    q = gammaincc(k / 2, jnp.where(inside, x, 1) / 2)
    return jnp.where(x <= 0, 1, jnp.where(inside, q, 0)).astype(x.dtype)


def _initial_y(p, a):
    """Starting point y = T/2 for the Halley iterations, within a few percent of the root."""
    z = -ndtri(p)
    c = 1 / (9 * a)  # 2 / (9 dof)
    t = 1 - c + z * jnp.sqrt(c)
    y_wh = a * jnp.maximum(t, 0) ** 3  # Wilson–Hilferty
    # Far upper tail, where Wilson–Hilferty overshoots into gammaincc underflow:
    # Q(a, y) ~ y^(a-1) e^-y / Γ(a), solved by fixed-point iteration.
    u = -jnp.log(p) - gammaln(a)
    y_as = jnp.maximum(u, 1)
    for _ in range(3):
        y_as = jnp.maximum(u + (a - 1) * jnp.log(y_as), 1)
    y_upper = jnp.where(y_as > 2 * a + 20, jnp.minimum(y_wh, y_as), y_wh)
    # Lower tail (pfa near 1): P(a, y) <= y^a / Γ(a + 1) gives a lower bound on y.
    y_lower = jnp.maximum(y_wh, jnp.exp((jnp.log1p(-p) + gammaln(a + 1)) / a))
    return jnp.where(p <= 0.5, y_upper, y_lower)


@jax.custom_jvp
def _chi2_isf(p, k):
    a = k / 2
    upper = p <= 0.5
    # Solve log Q(a, y) = log p (or log P(a, y) = log(1 - p) in the lower tail): in log
    # space the function is nearly linear in both tails, so Halley converges in a few steps.
    log_target = jnp.where(upper, jnp.log(p), jnp.log1p(-p))
    sign = jnp.where(upper, -1, 1).astype(p.dtype)

    def halley(_, y):
        q = jnp.where(upper, gammaincc(a, y), gammainc(a, y))
        g = jnp.log(q) - log_target
        h = jnp.exp((a - 1) * jnp.log(y) - y - gammaln(a) - jnp.log(q))  # |d log q / dy|
        dg, d2g = sign * h, sign * h * ((a - 1) / y - 1) - h * h
        step = g / dg
        step = step / (1 - step * d2g / (2 * dg))
        # Underflowed q: the iterate went too deep into the tail; step back towards the bulk.
        y_new = jnp.where(jnp.isfinite(step), y - step, jnp.where(upper, y / 2, 2 * y))
        return jnp.clip(y_new, y / 8, 8 * y)

    return 2 * jax.lax.fori_loop(0, _HALLEY_STEPS, halley, _initial_y(p, a))


def _chi2_isf_jvp(primals, tangents):
    p, k = primals
    dp, dk = tangents
    t = _chi2_isf(p, k)
    # Implicit differentiation of chi2_sf(t, k) = p, with d sf / dt = -pdf(t).
    rhs = jnp.zeros_like(t) if isinstance(dp, SymbolicZero) else dp
    if not isinstance(dk, SymbolicZero):
        rhs = rhs - jax.jvp(lambda k_: _chi2_sf_scalar(t, k_), (k,), (dk,))[1]
    return t, -rhs * jnp.exp(-_chi2_log_pdf(t, k))


_chi2_isf.defjvp(_chi2_isf_jvp, symbolic_zeros=True)
_chi2_isf_v = jax.jit(jnp.vectorize(_chi2_isf))
_chi2_sf_v = jax.jit(jnp.vectorize(_chi2_sf_scalar))


def chi2_threshold(pfa, dof) -> jax.Array:
    """Consistency threshold T for a false-alarm probability (Eq. 2.13).

    T = χ²cdf⁻¹(1 − pfa | dof), i.e. `chi2_sf(T, dof) == pfa`. `pfa` in (0, 1) and
    `dof` ≥ 1 (may be traced, integer or real) broadcast together; returns that shape.
    Differentiable in both, via implicit differentiation (dT/dpfa = −1/pdf(T)).

    Accuracy against `scipy.stats.chi2.isf`, relative, over pfa 1e-9…0.5, dof 1…60:
    1.5e-14 in float64 (2e-13 over pfa 1e-300…1 − 1e-15, dof 1…1e4); 3e-6 in float32.
    """
    _check_pfa(pfa)
    _check_dof(dof)
    return _chi2_isf_v(*_broadcast(_dtype(pfa, dof), pfa=pfa, dof=dof))


def chi2_sf(x, dof) -> jax.Array:
    """Chi-square survival function P(χ²_dof > x) = Q(dof/2, x/2) (Eq. 2.11).

    `x` (any real; x ≤ 0 gives 1, +inf gives 0) and `dof` ≥ 1 broadcast together.
    Accuracy is that of `jax.scipy.special.gammaincc`, relative to scipy over dof 1…60:
    3e-14 in float64 (values ≥ 1e-300), 1e-5 in float32 (values ≥ 1e-30).
    """
    _check_dof(dof)
    return _chi2_sf_v(*_broadcast(_dtype(x, dof), x=x, dof=dof))


# ------------------------------------------------------------------ noncentral chi-square


def _window(j_star, dtype):
    """`_N_TERMS` consecutive mixture indices j centred on the dominant term `j_star`."""
    j0 = jnp.maximum(jnp.floor(j_star) - _N_TERMS // 2, 0)
    return j0 + jnp.arange(_N_TERMS, dtype=dtype)


def _dominant_j(a, mu, y):
    # Where pois(j; mu) × chi2-density(a + j) peaks: j (a + j) = mu y (stable root form).
    return 2 * mu * y / (a + jnp.sqrt(a * a + 4 * mu * y))


def _ncx2_log_cdf(x, k, lam):
    """log Σ_j Pois(j; λ/2) P(k/2 + j, x/2), for 0 < x < inf and finite λ."""
    a, y, mu = k / 2, x / 2, lam / 2
    # The CDF terms P(a + j, y) fall off fast in j once a + j > y, pulling the dominant
    # term below the Poisson mode in the lower tail (small P(MD) at large λ).
    j = _window(jnp.minimum(mu, _dominant_j(a, mu, y)), x.dtype)
    # Finite floor instead of log 0 (λ = 0): exp() of it is still 0, and tangents stay finite.
    log_pois = jnp.maximum(xlogy(j, mu) - mu - gammaln(j + 1), _LOG_TINY)
    log_step = (a + j) * jnp.log(y) - y - gammaln(a + j + 1)
    top = gammainc(a + j[-1] + 1, y)
    log_top = jnp.where(top > 0, jnp.log(jnp.where(top > 0, top, 1)), _LOG_TINY)

    def accumulate(carry, terms):
        log_p, log_cdf = carry
        log_step, log_pois = terms
        # P(a + j) = P(a + j + 1) + y^(a+j) e^-y / Γ(a + j + 1): adding positive increments
        # from the top of the window down keeps full relative accuracy in both tails.
        log_p = jnp.logaddexp(log_p, log_step)
        return (log_p, jnp.logaddexp(log_cdf, log_pois + log_p)), None

    init = (log_top, jnp.asarray(_LOG_TINY, x.dtype))
    (_, log_cdf), _ = jax.lax.scan(accumulate, init, (log_step, log_pois), reverse=True)
    return log_cdf


def _ncx2_log_lr(x, k, lam):
    """log f(x; k, λ) − log f(x; k, 0): the likelihood ratio of fault against no fault."""
    a, y, mu = k / 2, x / 2, lam / 2
    j = _window(_dominant_j(a, mu, y), x.dtype)
    return logsumexp(xlogy(j, mu * y) - gammaln(j + 1) - gammaln(a + j) + gammaln(a)) - mu


def _ncx2_pdf(x, k, lam):
    return jnp.exp(_ncx2_log_lr(x, k, lam) + _chi2_log_pdf(x, k))


def _interior(x, lam):
    inside = (x > 0) & (x < jnp.inf) & (lam < jnp.inf)
    return inside, jnp.where(inside, x, 1), jnp.where(inside, lam, 0)


@jax.custom_jvp
def _ncx2_cdf(x, k, lam):
    inside, x_, lam_ = _interior(x, lam)
    cdf = jnp.exp(jnp.minimum(_ncx2_log_cdf(x_, k, lam_), 0))  # float32 rounding can pass 1
    return jnp.where(inside, cdf, (x == jnp.inf).astype(x.dtype))


def _ncx2_cdf_jvp(primals, tangents):
    x, k, lam = primals
    dx, dk, dlam = tangents
    inside, x_, lam_ = _interior(x, lam)
    dcdf = jnp.zeros_like(x)
    if not isinstance(dx, SymbolicZero):
        dcdf = dcdf + _ncx2_pdf(x_, k, lam_) * dx
    if not isinstance(dlam, SymbolicZero):
        # dF(x; k, λ)/dλ = (F(x; k + 2, λ) − F(x; k, λ)) / 2 = −f(x; k + 2, λ)
        dcdf = dcdf - _ncx2_pdf(x_, k + 2, lam_) * dlam
    if not isinstance(dk, SymbolicZero):
        dcdf = dcdf + jax.jvp(lambda k_: jnp.exp(_ncx2_log_cdf(x_, k_, lam_)), (k,), (dk,))[1]
    return _ncx2_cdf(x, k, lam), jnp.where(inside, dcdf, 0)


_ncx2_cdf.defjvp(_ncx2_cdf_jvp, symbolic_zeros=True)
_ncx2_cdf_v = jax.jit(jnp.vectorize(_ncx2_cdf))


def ncx2_cdf(x, dof, lam) -> jax.Array:
    """Noncentral chi-square CDF, P(MD) of Eq. 3.2 when x is the threshold.

    A Poisson mixture Σ_j Pois(j; λ/2) χ²cdf(x | dof + 2j), summed in log space over
    256 terms centred on the dominant one. `x` (x ≤ 0 gives 0, +inf gives 1), `dof` ≥ 1
    and `lam` ≥ 0 (+inf gives 0) broadcast together. λ = 0 is the central CDF.
    Differentiable in all three (d/dx and d/dλ in closed form: pdfs of the mixture).

    Accuracy, relative, in both tails wherever the CDF is ≥ 1e-300, dof 1…60: 3e-13 in
    float64 against `scipy.stats.ncx2.cdf` for λ 0…200; 1e-12 against an exhaustive sum
    for λ ≤ 700 (scipy itself loses digits in the far lower tail there); 4e-9 at λ = 1000.
    Beyond, the window truncates the mixture, in the bulk first (λ = 2000: 4e-5 near the
    mean, 5e-8 below 0.9 × mean). float32, λ ≤ 200, CDF ≥ 1e-30: 8e-5 (the log-space
    terms reach ~10³, where float32 keeps few digits).
    """
    _check_dof(dof)
    _check_lam(lam)
    return _ncx2_cdf_v(*_broadcast(_dtype(x, dof, lam), x=x, dof=dof, lam=lam))


# ------------------------------------------------------------------------- noncentrality


def noncentrality(sigmas, j, bias) -> jax.Array:
    """λ of a bias on value `j` at a same-quantity node (H = column of ones; App. A).

    λ = b² w_j (1 − w_j / W), w_i = 1/σ_i², W = Σ w_i, computed as b² / (σ_j² + σ_o²)
    with σ_o² = 1 / Σ_{i≠j} w_i the variance of the other values' weighted mean: no
    cancellation, and exact values (σ = 0) take their limits: j exact gives b² Σ_{i≠j} w_i,
    another exact gives b² w_j, j and another exact give +inf (0 if b = 0).

    sigmas: [m], finite, ≥ 0. j: integer index. bias: any shape; λ has its shape.
    Equal σ gives (b/σ)² (m − 1)/m (Sturza, Eq. A.23).
    """
    _check("sigmas", sigmas, lambda v: np.isfinite(v) & (v >= 0), "be finite and non-negative")
    _check("bias", bias, np.isfinite, "be finite")
    if np.ndim(sigmas) != 1 or np.shape(sigmas)[0] == 0:
        raise ValueError(f"sigmas must be a non-empty 1-D array [m]; got shape {np.shape(sigmas)}")
    _check_index(j, np.shape(sigmas)[0])
    dtype = _dtype(sigmas, bias)
    s, b = jnp.asarray(sigmas, dtype), jnp.asarray(bias, dtype)
    is_j = jnp.arange(s.shape[0]) == j
    exact = s == 0
    # Double `where`s keep 1/0 out of both the values and the gradients.
    w = jnp.where(exact, 0, 1 / jnp.where(exact, 1, s) ** 2)
    w_others = jnp.sum(jnp.where(is_j, 0, w))
    others_exact = jnp.any(exact & ~is_j)
    var_others = jnp.where(
        others_exact | (w_others == 0),
        jnp.where(others_exact, 0, jnp.inf),  # no other value at all: nothing to compare with
        1 / jnp.where(w_others > 0, w_others, 1),
    ).astype(dtype)
    var = jnp.sum(jnp.where(is_j, s, 0)) ** 2 + var_others
    per_b2 = jnp.where(var == 0, jnp.inf, 1 / jnp.where(var == 0, 1, var)).astype(dtype)
    return jnp.where(b == 0, 0, b**2 * per_b2).astype(dtype)


def noncentrality_general(H, sigmas, j, bias) -> jax.Array:
    """λ of a bias on measurement `j` for a general geometry (App. A).

    λ = b² (Sᵀ W S)_jj = b² (W S)_jj = b² w_j (1 − P_jj), with P the projection onto the
    whitened columns W^½ H (so P_jj is measurement j's leverage). H: [M, N] of full column
    rank; sigmas: [M], finite, > 0; j: integer index; bias: any shape, λ has its shape.
    """
    if np.ndim(H) != 2:
        raise ValueError(f"H must be a 2-D array [M, N]; got shape {np.shape(H)}")
    m, n = np.shape(H)
    if np.shape(sigmas) != (m,):
        raise ValueError(f"sigmas must have shape [M] = ({m},) to match H; got {np.shape(sigmas)}")
    _check("sigmas", sigmas, lambda v: np.isfinite(v) & (v > 0), "be finite and positive")
    _check("H", H, np.isfinite, "be finite")
    _check("bias", bias, np.isfinite, "be finite")
    h = _concrete(H)
    if h is not None and np.linalg.matrix_rank(h) < n:
        raise ValueError(f"H must have full column rank {n}; got rank {np.linalg.matrix_rank(h)}")
    _check_index(j, m)
    dtype = _dtype(H, sigmas, bias)
    s = jnp.asarray(sigmas, dtype)
    q, _ = jnp.linalg.qr(jnp.asarray(H, dtype) / s[:, None])
    per_b2 = jnp.maximum(1 - jnp.sum(q[j] ** 2), 0) / s[j] ** 2
    return jnp.asarray(bias, dtype) ** 2 * per_b2


# ------------------------------------------------------------------- performance and FOM


def expected_pmd(pfa, dof, lam) -> jax.Array:
    """Expected P(MD) of a fault with noncentrality `lam` at false-alarm rate `pfa` (Eq. 3.3).

    ncx2_cdf(chi2_threshold(pfa, dof), dof, lam); arguments broadcast together.
    Differentiable in pfa (and lam, dof). Relative accuracy against scipy over pfa
    1e-9…0.5, dof 1…60, λ ≤ 200: 2.3e-13 in float64, 1e-4 in float32.
    """
    _check_pfa(pfa)
    _check_dof(dof)
    _check_lam(lam)
    p, k, lam = _broadcast(_dtype(pfa, dof, lam), pfa=pfa, dof=dof, lam=lam)
    return _ncx2_cdf_v(_chi2_isf_v(p, k), k, lam)


def fom(pfa, pmd, c1=1.0, c2=1.0) -> jax.Array:
    """Figure of merit 1 − (c1·P(FA) + c2·P(MD)) / (c1 + c2) (Eq. 3.6; c1 = c2 = 1 in the thesis).

    pfa, pmd in [0, 1] (estimated rates may be 0 or 1); c1, c2 ≥ 0, not both 0. All broadcast.
    """
    _check_pfa(pfa, closed=True)
    _check_pfa(pmd, "pmd", closed=True)
    _check_costs(c1, c2)
    p, q, c1, c2 = _broadcast(_dtype(pfa, pmd, c1, c2), pfa=pfa, pmd=pmd, c1=c1, c2=c2)
    return 1 - (c1 * p + c2 * q) / (c1 + c2)


def _optimal_pfa(k, lam, c1, c2):
    # d/dT of c1·P(FA) + c2·P(MD) is f0(T) (c2·LR(T) − c1), with LR = f_λ / f_0 increasing
    # in T (monotone likelihood ratio): the optimum is the threshold where LR = c1/c2
    # (Neyman–Pearson), found by bisection on T. A tie (LR = c1/c2 throughout) moves to
    # larger T, i.e. the smallest pfa.
    log_ratio = jnp.log(c1) - jnp.log(c2)

    def bisect(_, bracket):
        lo, hi = bracket
        mid = (lo + hi) / 2
        # λ = inf: LR -> 0 at every finite T, so always move to larger T
        right = (_ncx2_log_lr(mid, k, lam) <= log_ratio) | (lam == jnp.inf)
        return jnp.where(right, mid, lo), jnp.where(right, hi, mid)

    pfa_range = jnp.array([_PFA_MAX, _PFA_MIN], k.dtype)
    t_range = _chi2_isf(pfa_range, jnp.stack([k, k]))  # one call: igamma is slow to compile
    lo, hi = jax.lax.fori_loop(0, _BISECTIONS, bisect, (t_range[0], t_range[1]))
    return jnp.clip(_chi2_sf_scalar((lo + hi) / 2, k), pfa_range[1], pfa_range[0])


_optimal_pfa_v = jax.jit(jnp.vectorize(_optimal_pfa))


def optimal_pfa(dof, lam, c1=1.0, c2=1.0) -> jax.Array:
    """The P(FA) in [1e-12, 0.5] that maximizes the expected FOM (Eqs. 3.3, 3.6).

    Replaces the thesis's precomputed table. It solves f(T; dof, λ) / f(T; dof, 0) = c1/c2
    for the threshold T by bisection; the FOM is unimodal in T, so this is the global
    optimum, to float resolution. Boundary cases: if the optimum lies beyond the range the
    nearer end is returned; λ = 0 with c1 = c2 makes every pfa tie (FOM = 1/2): returns
    1e-12, the smallest pfa; c2 = 0 gives 1e-12, c1 = 0 gives 0.5.

    dof ≥ 1, lam ≥ 0 (+inf gives 1e-12), c1, c2 ≥ 0 (not both 0) broadcast together.
    float32 agrees with float64 to 1.4e-5 relative. Not differentiable.
    """
    _check_dof(dof)
    _check_lam(lam)
    _check_costs(c1, c2)
    return _optimal_pfa_v(*_broadcast(_dtype(dof, lam, c1, c2), dof=dof, lam=lam, c1=c1, c2=c2))
