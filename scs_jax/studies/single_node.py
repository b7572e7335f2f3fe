"""The single-node study of thesis §3.3.2 (Figs. 11–13): SCS against FT at one node.

Three values of one quantity meet at a node: x1 and x2 with standard deviation σ0,
x3 with σ3 = ratio · σ0. A fault is a deterministic bias b on x2. Per point, `trials`
nominal and `trials` faulty trials are drawn (the thesis: 1000 + 1000) and scored by

- **SCS**: D (Eq. 2.8) > χ²⁻¹(1 − P(FA) | dof) (Eq. 2.13), with the P(FA) that maximises
  the expected FOM for the known fault mode: `optimal_pfa(dof, λ)`, λ the noncentrality
  of a bias b on x2 (Appendix A). Its expected curve is FOM(P(FA), P(MD) of Eq. 3.3).
- **FT**: max − min > T (Fesq's Marple, §2.2.1), T chosen to maximise the empirical FOM
  (Eq. 3.6, c1 = c2 = 1) of the very trials it is scored on, as in the thesis. Because
  that flatters FT (SPEC §10.2), it is also scored on a second, fresh set of trials.

FOM retention = FOM(ratio 10) / FOM(ratio 1); the thesis reports 97 % for SCS and 87 %
for FT. The two-value variant (Fig. 13) has x1 (σ0) and x2 (ratio · σ0), the bias on
x2 and dof = 1; there FT and SCS coincide.

Two decisions the thesis leaves open (SPEC §10.1), both parameters here:

- `axis`: "sd-ratio" reads the x-axis label literally, σ3 = ratio · σ0;
  "variance-ratio" reads it as σ3² / σ0², so σ3 = √ratio · σ0.
- `bias`: never stated. The default (`bias=None`) is the bias at which SCS's expected
  FOM at ratio 1 equals 0.99, the starting value of the SCS curves in Fig. 12
  (`calibrate_bias`). It is fixed by that starting point, never by the retentions;
  `bias_sensitivity` shows how the retentions move with it.

Random draws: one `jax.random` key per (seed, number of values, ratio), independent of
the axis reading and of the bias, so the two readings share their ratio-1 trials and a
bias scan uses common random numbers. Everything per point is vectorised; the only
Python loop is over the ratio points.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import scipy.optimize
from jax import Array

from ..parity import node_wls
from ..stats import chi2_threshold, expected_pmd, fom, noncentrality, optimal_pfa

__all__ = [
    "AXES",
    "DEFAULT_RATIOS",
    "QUICK_RATIOS",
    "THESIS_RETENTION",
    "bias_sensitivity",
    "calibrate_bias",
    "expected_point",
    "optimal_ft_threshold",
    "run_study",
    "sigmas_for",
    "simulate_trials",
]

AXES = ("sd-ratio", "variance-ratio")
DEFAULT_RATIOS = tuple(float(r) for r in range(1, 16))
QUICK_RATIOS = (1.0, 2.0, 5.0, 10.0, 15.0)
DEFAULT_TRIALS = 1000
QUICK_TRIALS = 200
SENSITIVITY_BIASES = (3.0, 4.0, 5.0, 6.0, 7.0)  # in units of σ0
THESIS_RETENTION = {"scs": 0.97, "ft": 0.87}
THESIS_FOM_AT_RATIO_1 = 0.99  # SCS's starting value, read off Fig. 12
FAULTY = 1  # the bias is on x2 (index 1)
RETENTION_RATIOS = (1.0, 10.0)


def _check_axis(axis: str) -> None:
    if axis not in AXES:
        raise ValueError(f"axis must be one of {AXES}; got {axis!r}.")


def sigmas_for(ratio: float, axis: str, n_values: int = 3, sigma0: float = 1.0) -> np.ndarray:
    """Standard deviations [n_values] at one point: σ0 for all but the last value.

    The last value (x3; x2 in the two-value study) has σ = ratio · σ0 ("sd-ratio") or
    √ratio · σ0 ("variance-ratio", reading the axis as σ²/σ0²).
    """
    _check_axis(axis)
    if n_values < 2:
        raise ValueError(f"n_values must be >= 2 (a node needs two values); got {n_values}.")
    if not ratio > 0:
        raise ValueError(f"ratio must be > 0; got {ratio!r}.")
    last = ratio * sigma0 if axis == "sd-ratio" else math.sqrt(ratio) * sigma0
    return np.array([sigma0] * (n_values - 1) + [last])


@jax.jit
def optimal_ft_threshold(
    nominal_ranges: Array, faulty_ranges: Array, c1: float = 1.0, c2: float = 1.0
) -> tuple[Array, Array]:
    """The FT threshold with the best empirical FOM (Eq. 3.6), found exactly.

    Args:
        nominal_ranges: max − min of each nominal trial [n_nominal].
        faulty_ranges: max − min of each faulty trial [n_faulty].
        c1, c2: the FOM's weights of P(FA) and P(MD).

    FT rejects when range > T, so P(FA)(T) and P(MD)(T) are step functions that change
    only at the observed ranges: every threshold in [u_k, u_k+1) between consecutive
    distinct pooled ranges scores alike. All of them are scored at once from the sorted
    ranges (`searchsorted`), together with "reject everything" (T below every range).
    Returns (T, FOM) with T the midpoint of the best interval (the largest range if the
    best is to reject nothing; just below the smallest if it is to reject everything, which
    wins only when strictly better); among equal FOMs the smallest threshold wins.
    """
    nom = jnp.sort(nominal_ranges)
    fau = jnp.sort(faulty_ranges)
    cand = jnp.sort(jnp.concatenate([nom, fau]))
    dtype = jnp.result_type(nom, fau)
    n_fa = nom.size - jnp.searchsorted(nom, cand, side="right")
    pfa = n_fa.astype(dtype) / nom.size
    pmd = jnp.searchsorted(fau, cand, side="right").astype(dtype) / fau.size
    foms = 1 - (c1 * pfa + c2 * pmd) / (c1 + c2)
    k = jnp.argmax(foms)
    nxt = jnp.searchsorted(cand, cand[k], side="right")
    upper = cand[jnp.minimum(nxt, cand.size - 1)]
    t = jnp.where(nxt < cand.size, (cand[k] + upper) / 2, cand[k])
    reject_all = 1 - c1 / (c1 + c2) + jnp.zeros_like(foms[k])  # P(FA) = 1, P(MD) = 0
    below = jnp.nextafter(cand[0], jnp.asarray(-jnp.inf, cand.dtype))
    use_all = reject_all > foms[k]
    return jnp.where(use_all, below, t), jnp.where(use_all, reject_all, foms[k])


@partial(jax.jit, static_argnames=("trials", "width"))
def _draw(key: Array, trials: int, width: int) -> Array:
    """Standard normals [4, trials, width]: nominal, faulty, fresh nominal, fresh faulty."""
    return jax.random.normal(key, (4, trials, width))


@jax.jit
def _trial_statistics(z: Array, sigmas: Array, bias: Array) -> tuple[Array, Array]:
    """D (Eq. 2.8) and range for the 4 sets of `_draw`, each [4, trials].

    Values are z · σ, plus the bias on x2 in the faulty sets (1 and 3).
    """
    m = sigmas.shape[0]
    shift = jnp.where(jnp.arange(m) == FAULTY, bias, 0.0)
    faulty_set = jnp.array([False, True, False, True])
    x = z[..., :m] * sigmas[None, None, :]
    x = x + jnp.where(faulty_set[:, None, None], shift[None, None, :], 0.0)
    flat = x.reshape(-1, m)
    d = jax.vmap(node_wls, in_axes=(0, None, None))(flat, sigmas**2, jnp.ones(m, bool)).statistic
    return d.reshape(x.shape[:2]), jnp.max(x, axis=-1) - jnp.min(x, axis=-1)


def _rates(stat_nominal: Array, stat_faulty: Array, threshold) -> tuple[float, float]:
    """(P(FA), P(MD)) of the test `stat > threshold`."""
    return float(jnp.mean(stat_nominal > threshold)), float(jnp.mean(stat_faulty <= threshold))


def _fom(pfa: float, pmd: float, c1: float, c2: float) -> float:
    return float(fom(pfa, pmd, c1, c2))


def expected_point(
    sigmas: Sequence[float], bias: float, c1: float = 1.0, c2: float = 1.0
) -> dict[str, float]:
    """SCS's design and expected performance for a bias on x2 (Eqs. 2.13, 3.3, 3.6).

    Returns λ (Appendix A), the optimal input P(FA), the χ² threshold, and the expected
    P(MD) and FOM.
    """
    sig = jnp.asarray(np.asarray(sigmas, float))
    dof = float(sig.shape[0] - 1)
    lam = float(noncentrality(sig, FAULTY, bias))
    pfa = float(optimal_pfa(dof, lam, c1, c2))
    pmd = float(expected_pmd(pfa, dof, lam))
    return {
        "lam": lam,
        "pfa_input": pfa,
        "threshold": float(chi2_threshold(pfa, dof)),
        "pmd_expected": pmd,
        "fom_expected": _fom(pfa, pmd, c1, c2),
    }


def _point_key(seed: int, n_values: int, ratio: float) -> Array:
    key = jax.random.fold_in(jax.random.key(seed), n_values)
    return jax.random.fold_in(key, int(round(ratio * 1000)))


def simulate_trials(
    ratio: float,
    bias: float,
    *,
    axis: str = "sd-ratio",
    trials: int = DEFAULT_TRIALS,
    seed: int = 0,
    n_values: int = 3,
    sigma0: float = 1.0,
) -> tuple[Array, Array]:
    """The trials `run_study` scores at one point: (D, range), each [4, trials].

    Rows: nominal, faulty (bias on x2), fresh nominal, fresh faulty. D is Eq. 2.8
    (`node_wls`), the range is FT's max − min.
    """
    sig = jnp.asarray(sigmas_for(ratio, axis, n_values, sigma0))
    # One draw shape for both studies (compiled once); the two-value study uses 2 columns.
    z = _draw(_point_key(seed, n_values, ratio), trials, max(n_values, 3)).astype(sig.dtype)
    return _trial_statistics(z, sig, jnp.asarray(bias, sig.dtype))


def _simulate_point(
    ratio: float,
    *,
    axis: str,
    n_values: int,
    bias: float,
    trials: int,
    seed: int,
    sigma0: float,
    c1: float,
    c2: float,
) -> dict[str, Any]:
    sigmas = sigmas_for(ratio, axis, n_values, sigma0)
    scs = expected_point(sigmas, bias, c1, c2)
    d, rng = simulate_trials(
        ratio, bias, axis=axis, trials=trials, seed=seed, n_values=n_values, sigma0=sigma0
    )
    scs_pfa, scs_pmd = _rates(d[0], d[1], scs["threshold"])
    fresh_pfa, fresh_pmd = _rates(d[2], d[3], scs["threshold"])
    t_ft, _ = optimal_ft_threshold(rng[0], rng[1], c1, c2)
    ft_pfa, ft_pmd = _rates(rng[0], rng[1], t_ft)
    ft_fresh_pfa, ft_fresh_pmd = _rates(rng[2], rng[3], t_ft)
    return {
        "ratio": float(ratio),
        "sigmas": [float(s) for s in sigmas],
        "scs": {
            **scs,
            "pfa": scs_pfa,
            "pmd": scs_pmd,
            "fom": _fom(scs_pfa, scs_pmd, c1, c2),
            "fresh": {
                "pfa": fresh_pfa,
                "pmd": fresh_pmd,
                "fom": _fom(fresh_pfa, fresh_pmd, c1, c2),
            },
        },
        "ft": {
            "threshold": float(t_ft),
            "pfa": ft_pfa,
            "pmd": ft_pmd,
            "fom": _fom(ft_pfa, ft_pmd, c1, c2),
            "fresh": {
                "pfa": ft_fresh_pfa,
                "pmd": ft_fresh_pmd,
                "fom": _fom(ft_fresh_pfa, ft_fresh_pmd, c1, c2),
            },
        },
    }


def calibrate_bias(
    target_fom: float = THESIS_FOM_AT_RATIO_1,
    n_values: int = 3,
    sigma0: float = 1.0,
    c1: float = 1.0,
    c2: float = 1.0,
) -> float:
    """The bias b at which SCS's expected FOM at ratio 1 (all σ = σ0) is `target_fom`.

    The expected FOM with the optimal P(FA) rises monotonically with b; solved by Brent's
    method on b / σ0 ∈ [0.01, 100].
    """
    if not 0.5 < target_fom < 1:
        raise ValueError(f"target_fom must lie in (0.5, 1); got {target_fom!r}.")
    sigmas = [sigma0] * n_values

    def gap(b: float) -> float:
        return expected_point(sigmas, b * sigma0, c1, c2)["fom_expected"] - target_fom

    return float(scipy.optimize.brentq(gap, 0.01, 100.0, xtol=1e-10)) * sigma0


def _retention(points: list[dict[str, Any]], get) -> float:
    by_ratio = {p["ratio"]: p for p in points}
    lo, hi = (by_ratio[r] for r in RETENTION_RATIOS)
    return get(hi) / get(lo)


def _retention_se(points: list[dict[str, Any]], method: str, trials: int) -> float:
    """Binomial standard error of FOM(10)/FOM(1) (delta method, rates at their estimates).

    For FT tuned on the scored trials this ignores the tuning's optimism.
    """
    by_ratio = {p["ratio"]: p[method] for p in points}
    lo, hi = (by_ratio[r] for r in RETENTION_RATIOS)

    def rel_var(r):
        var = (r["pfa"] * (1 - r["pfa"]) + r["pmd"] * (1 - r["pmd"])) / (4 * trials)
        return var / r["fom"] ** 2

    return hi["fom"] / lo["fom"] * math.sqrt(rel_var(lo) + rel_var(hi))


def run_study(
    ratios: Sequence[float] = DEFAULT_RATIOS,
    bias: float | None = None,
    trials: int = DEFAULT_TRIALS,
    seed: int = 0,
    axis: str = "sd-ratio",
    n_values: int = 3,
    sigma0: float = 1.0,
    c1: float = 1.0,
    c2: float = 1.0,
) -> dict[str, Any]:
    """One curve of Figs. 11–13: SCS and FT over the σ ratios.

    Args:
        ratios: the x-axis points; must include 1 and 10 (retention = FOM(10) / FOM(1)).
        bias: fault bias on x2, same units as σ0; None = `calibrate_bias(sigma0=sigma0)`
            (the three-value calibration, used for the two-value study too).
        trials: nominal trials and faulty trials per point, each (also the size of the
            fresh set FT is scored on).
        axis: "sd-ratio" or "variance-ratio" (see `sigmas_for`).
        n_values: 3 (Figs. 11–12) or 2 (Fig. 13).

    Returns a JSON-ready dict: bias, axis, n_values, trials, seed, sigma0, points (one per
    ratio: sigmas; scs: lam, pfa_input, threshold, pmd/fom_expected, empirical pfa, pmd,
    fom and the same on the fresh set; ft: threshold, pfa, pmd, fom and fresh) and
    retention (scs, ft, ft_fresh, scs_fresh, scs_expected, and the binomial standard
    errors scs_se, ft_se).
    """
    _check_axis(axis)
    ratios = [float(r) for r in ratios]
    missing = [r for r in RETENTION_RATIOS if r not in ratios]
    if missing:
        raise ValueError(
            f"ratios must include {RETENTION_RATIOS} (retention = FOM(10) / FOM(1)); "
            f"missing {missing}."
        )
    if len(set(ratios)) != len(ratios):
        raise ValueError(f"ratios must be distinct; got {ratios}.")
    if trials < 1:
        raise ValueError(f"trials must be >= 1; got {trials}.")
    if bias is None:
        bias = calibrate_bias(sigma0=sigma0, c1=c1, c2=c2)
    opts = dict(axis=axis, n_values=n_values, bias=float(bias), trials=trials, seed=seed)
    points = [_simulate_point(r, sigma0=sigma0, c1=c1, c2=c2, **opts) for r in ratios]
    retention = {
        "scs": _retention(points, lambda p: p["scs"]["fom"]),
        "ft": _retention(points, lambda p: p["ft"]["fom"]),
        "ft_fresh": _retention(points, lambda p: p["ft"]["fresh"]["fom"]),
        "scs_fresh": _retention(points, lambda p: p["scs"]["fresh"]["fom"]),
        "scs_expected": _retention(points, lambda p: p["scs"]["fom_expected"]),
        "scs_se": _retention_se(points, "scs", trials),
        "ft_se": _retention_se(points, "ft", trials),
    }
    return {**opts, "sigma0": sigma0, "points": points, "retention": retention}


def bias_sensitivity(
    biases: Sequence[float] = SENSITIVITY_BIASES,
    *,
    axis: str = "sd-ratio",
    trials: int = DEFAULT_TRIALS,
    seed: int = 0,
    sigma0: float = 1.0,
) -> list[dict[str, float]]:
    """Retentions for several biases (given in units of σ0), three values, ratios 1 and 10.

    The draws are those of `run_study` at the same seed (common random numbers).
    """
    rows = []
    for b in biases:
        s = run_study(RETENTION_RATIOS, b * sigma0, trials, seed, axis, 3, sigma0)
        at1, at10 = s["points"]
        rows.append(
            {
                "bias_sigma0": float(b),
                "scs_fom_expected_1": at1["scs"]["fom_expected"],
                "scs_fom_1": at1["scs"]["fom"],
                "ft_fom_1": at1["ft"]["fom"],
                **{f"retention_{k}": v for k, v in s["retention"].items()},
            }
        )
    return rows
