"""Tuned thresholds scored on held-out trials (`evaluate`: the engine's hard decisions,
counted as `montecarlo.Tally` and read by `montecarlo.metrics`) and the paired
difference of two methods on the same trials (`fom_difference`)."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from ..consistency import AbstractConsistencyTest
from ..diagnosis import detect, diagnose
from ..model import CompiledModel
from ..montecarlo import Tally, Trials, fom_interval, metrics, tally
from ..suspensions import candidate_masks
from ._data import _costs, _sample_chunks, _weights

_ISOLATION = (
    "correct_isolation_detected",
    "correct_isolation_all",
    "mean_suspects",
    "mean_extra_suspects",
    "isolation_failed",
)


class Evaluation(NamedTuple):
    """Hard-threshold results on held-out trials.

    metrics: JSON-ready dict, [value, lo, hi] at `level`: fom, pfa, pmd (Eq. 3.4
        weighted), pmd_modes (per mode), and with isolation correct_isolation_detected,
        correct_isolation_all, mean_suspects, mean_extra_suspects, isolation_failed
        (pooled over the faulty trials, `montecarlo.metrics`).
    detected: [n] bool per trial (for `fom_difference`).
    mode: [n] the trials' fault modes.
    """

    metrics: dict
    detected: np.ndarray
    mode: np.ndarray


class _DetectOnly(NamedTuple):
    detected: Any


def _detections(detected: np.ndarray, mode: np.ndarray, k: int) -> Tally:
    """The detection counts of mode k's trials (k = −1: the nominal ones), by the
    trials' labelled mode."""
    det, n = int(detected[mode == k].sum()), int((mode == k).sum())
    return Tally(nominal=n, false_alarms=det) if k < 0 else Tally(faulty=n, detected=det)


def _weighted(pfa: list, pmd_modes: list, w: np.ndarray, c1: float, c2: float):
    """P(MD) = Σ w_k P(MD_k) (Eq. 3.4), its half-width the per-mode ones weighted in
    quadrature, and the FOM (Eq. 3.6) from it and P(FA), the two half-widths combined
    in quadrature as in `montecarlo.metrics`. Each [value, lo, hi]."""
    v = float(np.dot(w, [p[0] for p in pmd_modes]))
    half = math.sqrt(sum((wk * (p[2] - p[1]) / 2) ** 2 for wk, p in zip(w, pmd_modes, strict=True)))
    pmd = [v, max(v - half, 0.0), min(v + half, 1.0)]
    return pmd, fom_interval(pfa, pmd, c1, c2)


def evaluate(
    model: CompiledModel,
    sampler: Callable[[Array, np.ndarray], Trials],
    mode: Sequence[int] | np.ndarray,
    *,
    test: AbstractConsistencyTest,
    weights: Sequence[float],
    seed: int,
    mode_names: Sequence[str] | None = None,
    isolate: bool = True,
    candidates: str | Sequence = "singles",
    chunk_size: int = 8192,
    c1: float = 1.0,
    c2: float = 1.0,
    level: float = 0.95,
    consistency_mode: str | Any = "one_pass",
) -> Evaluation:
    """Score `test` with hard thresholds on `len(mode)` fresh trials (seed: use one the
    tuning never saw): `diagnose` (or `detect` when `isolate=False`) in fixed-shape chunks.

    The FOM interval combines the Wilson half-widths of P(FA) and of the weighted P(MD)
    (itself the per-mode half-widths, weighted, in quadrature), as `montecarlo.metrics`.
    """
    mode = np.asarray(mode)
    w = _weights(weights)
    c1, c2 = _costs(c1, c2)
    if mode.ndim != 1 or mode.min(initial=-1) < -1 or mode.max(initial=-1) >= w.size:
        raise ValueError(f"mode must be [n] ints in -1 … {w.size - 1}.")
    names = list(mode_names) if mode_names is not None else [f"mode_{k}" for k in range(w.size)]
    if len(names) != w.size:
        raise ValueError(f"mode_names must name the {w.size} modes; got {len(names)}.")
    _, masks = candidate_masks(model, candidates)
    tallies = [Tally() for _ in range(w.size + 1)]  # index 0: nominal
    detected = np.zeros(mode.size, bool)

    def run(trials, n):
        if isolate:
            diag = diagnose(
                model,
                trials.readings,
                test=test,
                params=trials.params,
                candidates=candidates,
                mode=consistency_mode,
            )
        else:
            nodes = detect(
                model, trials.readings, test=test, params=trials.params, mode=consistency_mode
            )
            det = jnp.any(nodes.reject, axis=-1)
            diag = _DetectOnly(det)
        return jax.tree.map(lambda a: np.asarray(a)[:n], diag), np.asarray(trials.faulty)[:n]

    for start, n, (diag, faulty) in _sample_chunks(
        model, sampler, mode.size, seed, chunk_size, run
    ):
        m = mode[start : start + n]
        detected[start : start + n] = diag.detected
        if isolate:
            for k in range(-1, w.size):
                sel = m == k
                if sel.any():
                    sub = jax.tree.map(lambda a, sel=sel: a[sel], diag)
                    tallies[k + 1] = tallies[k + 1].merge(tally(sub, faulty[sel], masks))
    out: dict[str, Any] = {}
    out["trials"] = {
        "nominal": int((mode < 0).sum()),
        "faulty": {names[k]: int((mode == k).sum()) for k in range(w.size)},
    }
    out["pfa"] = metrics(_detections(detected, mode, -1), level=level)["pfa"]
    pmd_modes = [metrics(_detections(detected, mode, k), level=level)["pmd"] for k in range(w.size)]
    out["pmd_modes"] = dict(zip(names, pmd_modes, strict=True))
    out["pmd"], out["fom"] = _weighted(out["pfa"], pmd_modes, w, c1, c2)
    if isolate:
        faulty_tally = Tally()
        for t in tallies[1:]:
            faulty_tally = faulty_tally.merge(t)
        iso = metrics(faulty_tally.merge(tallies[0]), level=level)
        out.update({key: iso[key] for key in _ISOLATION})
        out["correct_isolation_modes"] = {
            names[k]: metrics(tallies[k + 1], level=level)["correct_isolation_all"]
            for k in range(w.size)
        }
    return Evaluation(out, detected, mode)


def fom_difference(
    a: Evaluation,
    b: Evaluation,
    weights: Sequence[float],
    *,
    c1: float = 1.0,
    c2: float = 1.0,
    level: float = 0.95,
) -> list[float]:
    """FOM(a) − FOM(b) on the same held-out trials, [value, lo, hi]: a paired normal
    interval (per-trial differences of the two methods' detections), much tighter than
    comparing the two FOM intervals when the methods agree on most trials."""
    if not np.array_equal(a.mode, b.mode):
        raise ValueError("fom_difference needs two evaluations of the same trials.")
    from scipy.stats import norm

    w = _weights(weights)
    c1, c2 = _costs(c1, c2)
    x = a.detected.astype(float) - b.detected.astype(float)
    mode = a.mode
    nominal = x[mode < 0]
    diff = c1 * nominal.mean()
    var = c1**2 * nominal.var(ddof=1) / nominal.size
    for k in range(w.size):
        xk = x[mode == k]
        diff -= c2 * w[k] * xk.mean()  # more detections: fewer missed
        var += (c2 * w[k]) ** 2 * xk.var(ddof=1) / xk.size
    d = -diff / (c1 + c2)
    half = float(norm.ppf(0.5 + level / 2)) * math.sqrt(var) / (c1 + c2)
    return [d, d - half, d + half]
