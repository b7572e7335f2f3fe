"""Fig. 21 of thesis §4.4.2: degrading temperature sensors and the thruster
superstructure.

    report, text = fig21("results")

Returns its JSON report (also written to `out_dir/fig21.json`, with a CSV and, when
matplotlib is installed, a PNG) and the printed text, ours beside the thesis's.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from scipy import optimize, stats

from ..apps.spacecraft import faults as F
from ..apps.spacecraft.model import spacecraft_model
from ..apps.spacecraft.params import N_THRUSTERS, THRUSTER_NAMES, SpacecraftParams
from ..apps.spacecraft.scenarios import sampler
from ..model import CompiledModel
from ..montecarlo import Tally, diagnosed_chunks, metrics, tally, wilson
from ..suspensions import candidate_masks
from ._common import point_seed
from .report import write_report, wrote

__all__ = ["FIG21_SNRS", "THESIS_FIG21", "fig21", "stuck_off_expected_extra"]

FIG21_SNRS = tuple(float(s) for s in range(11))
"""(Ton − Toff)/σ_T of Fig. 21; 0 is the model without temperature sensors (Fig. 17)."""
FIG21_THRUSTER, FIG21_PFA = 5, 0.003
FIG21_TRIALS, FIG21_QUICK_TRIALS, FIG21_CHUNK = 1000, 200, 200
THESIS_FIG21 = {
    "min_extra_suspects": 1,
    "no_sensor_extra_suspects": 17,
    "single_thruster_snr": 8,
    "trials_per_point": 1000,
    "pfa": FIG21_PFA,
    "source": "§4.4.2, Fig. 21",
    "claims": [
        "mean extra suspects >= 1 always: command sensor and thruster are a superstructure",
        "at least 17 extra components and sensors with no temperature sensor",
        "SNR of about 8 suffices for reliable isolation to a single thruster",
    ],
}


def stuck_off_expected_extra(snr: float, pfa: float = FIG21_PFA, n_sharing: int = 8) -> float:
    """Approximate mean extra suspects of a stuck-off y/z thruster at temperature SNR `snr`.

    The thruster, its command sensor and, for each of the other `n_sharing` − 1
    thrusters on the same axes, that thruster and its command sensor explain the
    acceleration nodes; the latter are suspects only when the faulty thruster's own
    c/T test (D ~ noncentral χ²₁ with λ = SNR²) passes. Ignores false alarms elsewhere
    and missed acceleration tests: 1 + 2 (n_sharing − 1) · P(pass). SNR 0: no test, so
    2 n_sharing − 1 (the Fig. 17 model).
    """
    if snr <= 0:
        return float(2 * n_sharing - 1)
    t1 = stats.chi2.isf(pfa, 1)
    return float(1 + 2 * (n_sharing - 1) * stats.ncx2.cdf(t1, 1, snr**2))


def _sampler64(model: CompiledModel, params: SpacecraftParams, faults: F.Faults):
    return sampler(model, params, faults, dtype=jnp.float64)


def _isolation_point(
    model: CompiledModel,
    sample,
    trials: int,
    seed: int,
    pfa: float,
    thruster: str,
    mode: str = "one_pass",
) -> dict[str, Any]:
    """Metrics of one Fig. 21 point, plus the suspect-set statistics `Tally` lacks."""
    names, masks = candidate_masks(model, "singles")
    thr = np.array([n in THRUSTER_NAMES for n in names])
    own = names.index(thruster)
    minimal_set = (thruster, "cmd_" + thruster.split("_")[1])
    minimal = np.isin(np.array(names), minimal_set)
    total = Tally()
    det, n_sus, correct, single, exact = [], [], [], [], []
    chunks = diagnosed_chunks(
        model,
        sample,
        trials,
        seed=seed,
        chunk_size=FIG21_CHUNK,
        pad_to=FIG21_CHUNK,
        pfa=pfa,
        mode=mode,
    )
    for _, diag, faulty in chunks:
        total = total.merge(tally(diag, faulty, masks))
        sus = np.asarray(diag.suspects)
        covers = ~np.any(faulty[:, None, :] & ~masks[None, :, :], axis=2)
        det.append(np.asarray(diag.detected))
        n_sus.append(sus.sum(axis=1))
        correct.append(np.any(sus & covers, axis=1))
        single.append(sus[:, own] & (sus[:, thr].sum(axis=1) == 1))
        exact.append(np.all(sus == minimal[None, :], axis=1))
    det, n_sus, correct, single, exact = map(np.concatenate, (det, n_sus, correct, single, exact))
    m = metrics(total)
    ok = det & correct
    sizes = np.bincount(n_sus[det], minlength=1)
    return {
        **m,
        "pd": list(wilson(total.detected, total.faulty)),
        "mean_extra_suspects_all": total.extra / total.faulty if total.faulty else math.nan,
        "mean_extra_suspects_correct": float(np.mean(n_sus[ok] - 1)) if ok.any() else math.nan,
        "mean_suspects_all": total.suspects / total.faulty if total.faulty else math.nan,
        "single_thruster": list(wilson(int(np.sum(det & single)), int(det.sum()))),
        "single_thruster_correct": list(wilson(int(np.sum(ok & single)), int(ok.sum()))),
        "minimal_set": list(wilson(int(np.sum(det & exact)), int(det.sum()))),
        "minimal_set_names": list(minimal_set),
        "suspect_set_sizes": {str(k): int(v) for k, v in enumerate(sizes) if v},
        "tally": total._asdict(),
    }


def _analytic_single_thruster_snr(pfa: float, level: float = 0.95) -> float:
    """SNR at which the faulty thruster's own c/T test rejects with probability `level`,
    so that the other thrusters drop out of the suspects (`stuck_off_expected_extra`)."""
    t1 = stats.chi2.isf(pfa, 1)
    return float(optimize.brentq(lambda s: stats.ncx2.cdf(t1, 1, s**2) - (1 - level), 0.1, 50))


def fig21(
    out_dir: str | Path | None = None,
    *,
    trials: int | None = None,
    seed: int = 0,
    quick: bool = False,
    snrs: Sequence[float] = FIG21_SNRS,
    thruster: int = FIG21_THRUSTER,
    pfa: float = FIG21_PFA,
    mode: str = "one_pass",
) -> tuple[dict[str, Any], str]:
    """Degrading temperature sensors and the thruster superstructure (§4.4.2, Fig. 21).

    `mode`: "one_pass" (the thesis's method, default) or "global" (the whole model's
    parity test at the same P(FA), now one test for the whole model).

    Thruster `thruster` (5) stuck off, all thrusters commanded ON, node P(FA) `pfa`
    (0.003), `trials` faulty trials per point (1000; quick 200), float64. SNR = (Ton − Toff)/σ_T:
    σ_T = 100 / SNR on every temperature sensor, in the simulator and the model alike
    (`with_sigma`: no recompile). SNR 0 is "no information": the Fig. 17 model without
    temperature sensors, which is also reported as its own line (`no_sensor`).

    Per point: mean extra suspects over detected faulty trials and over all faulty
    trials (SPEC §10.9), mean suspect-set size (both), correct isolation (both), the
    share of detected trials isolated to a single thruster (the faulty one is the only
    thruster among the suspects), the share isolated to the minimal superstructure
    {thruster, its command sensor}, and `stuck_off_expected_extra`.
    """
    start = time.perf_counter()
    trials = trials or (FIG21_QUICK_TRIALS if quick else FIG21_TRIALS)
    if trials < 1:
        raise ValueError(f"trials must be >= 1; got {trials}.")
    snrs = tuple(float(s) for s in snrs)
    if any(s < 0 for s in snrs):
        raise ValueError(f"SNRs must be >= 0 (0: no temperature sensor); got {snrs}.")
    name = THRUSTER_NAMES[F.thruster_index(thruster)]
    base = SpacecraftParams()
    faults = F.thruster_stuck_off(trials, thruster)
    with jax.enable_x64(True):  # float64, as the noise-free study: they share kernels
        no_t = spacecraft_model(base, temperature_sensors=False)
        # The no-sensor line: the Fig. 17 model (temperature readings are not read).
        no_sensor = _isolation_point(
            no_t, _sampler64(no_t, base, faults), trials, point_seed(seed, 0), pfa, name, mode
        )
        no_sensor["expected_extra_approx"] = stuck_off_expected_extra(0.0, pfa)
        with_t = spacecraft_model(base)
        points = []
        for i, snr in enumerate(snrs):
            t0 = time.perf_counter()
            if snr == 0:
                point = dict(no_sensor)
                model_name, sd = "fig17 (no temperature sensors)", math.inf
            else:
                sd = (base.temp_on - base.temp_off) / snr
                p = base.replace(temp_sd=sd)
                model = with_t.with_sigma(**{f"temp_{k}": sd for k in range(1, N_THRUSTERS + 1)})
                sample = _sampler64(model, p, faults)
                point = _isolation_point(
                    model, sample, trials, point_seed(seed, i), pfa, name, mode
                )
                point["expected_extra_approx"] = stuck_off_expected_extra(snr, pfa)
                model_name = "fig16"
            points.append(
                {
                    "snr": snr,
                    "temp_sd": sd,
                    "model": model_name,
                    **point,
                    "runtime_s": time.perf_counter() - t0,
                }
            )
    report = {
        "study": "fig21",
        "mode": mode,
        "thruster": name,
        "pfa": pfa,
        "trials": trials,
        "seed": seed,
        "thesis": THESIS_FIG21,
        "points": points,
        "no_sensor": no_sensor,
        "single_thruster_snr": _first_snr(points, "single_thruster_correct", 0.95),
        "single_thruster_snr_detected": _first_snr(points, "single_thruster", 0.95),
        "analytic_single_thruster_snr": _analytic_single_thruster_snr(pfa),
        "runtime_s": time.perf_counter() - start,
    }
    text = _fig21_text(report)
    if out_dir is not None:
        text += wrote(write_report(report, "fig21", out_dir, rows=_fig21_rows, plot=_plot_fig21))
    return report, text


def _first_snr(points: list[dict], key: str, level: float) -> float | None:
    """The smallest SNR from which on every point's `key` share is ≥ `level`."""
    ok = [p["snr"] for p in points if p["snr"] > 0]
    for s in sorted(ok):
        if all(p[key][0] >= level for p in points if p["snr"] >= s):
            return s
    return None


def _fig21_text(r: dict) -> str:
    th = r["thesis"]
    lines = [
        f"Fig. 21 (thesis §4.4.2): {r['thruster']} stuck off, node P(FA) {r['pfa']}, "
        f"{r['trials']} trials per point; extra suspects over detected / all faulty / "
        "correctly isolated trials",
        "  SNR |  σ_T  |  P(D)  | extra: det  all   corr. | approx | set size | correct (det)"
        " | single thruster (det / corr.) | isolation failed",
    ]
    for p in r["points"]:
        sd = "  -  " if not math.isfinite(p["temp_sd"]) else f"{p['temp_sd']:5.1f}"
        lines.append(
            f" {p['snr']:4.1f} | {sd} | {p['pd'][0]:.3f}  |      {p['mean_extra_suspects']:5.2f}"
            f" {p['mean_extra_suspects_all']:5.2f} {p['mean_extra_suspects_correct']:5.2f} |"
            f" {p['expected_extra_approx']:6.2f} |  {p['mean_suspects']:6.2f}  |"
            f"    {p['correct_isolation_detected'][0]:6.1%}     |"
            f"      {p['single_thruster'][0]:6.1%} / {p['single_thruster_correct'][0]:6.1%}"
            f"       |   {p['isolation_failed'][0]:5.1%}"
        )
    ns = r["no_sensor"]
    sizes = ", ".join(f"{k}: {v}" for k, v in ns["suspect_set_sizes"].items())
    first = r["single_thruster_snr"]
    lines += [
        f"no temperature sensor (Fig. 17 model): mean extra {ns['mean_extra_suspects']:.2f} over"
        f" detected ({ns['mean_extra_suspects_correct']:.2f} over correctly isolated; suspect-set"
        f" sizes {{{sizes}}}); thesis: at least {th['no_sensor_extra_suspects']}",
        "minimum mean extra over SNR: "
        f"{min(p['mean_extra_suspects'] for p in r['points']):.2f} over detected, "
        f"{min(p['mean_extra_suspects_correct'] for p in r['points']):.2f} over correctly "
        f"isolated; thesis: >= {th['min_extra_suspects']} always",
        "single-thruster isolation in >= 95 % of correctly isolated trials from SNR "
        f"{first if first is not None else 'never (in the range)'} (of detected trials: "
        f"{r['single_thruster_snr_detected'] or 'never (in the range)'}); analytic "
        f"{r['analytic_single_thruster_snr']:.2f}; thesis: SNR ≈ {th['single_thruster_snr']}",
        f"runtime {r['runtime_s']:.1f} s",
    ]
    return "\n".join(lines)


def _fig21_rows(r: dict) -> list[dict]:
    return [
        {
            "snr": p["snr"],
            "temp_sd": p["temp_sd"],
            "model": p["model"],
            "trials": r["trials"],
            "pd": p["pd"][0],
            "mean_extra_detected": p["mean_extra_suspects"],
            "mean_extra_all": p["mean_extra_suspects_all"],
            "mean_extra_correct": p["mean_extra_suspects_correct"],
            "expected_extra_approx": p["expected_extra_approx"],
            "mean_suspects_detected": p["mean_suspects"],
            "mean_suspects_all": p["mean_suspects_all"],
            "correct_detected": p["correct_isolation_detected"][0],
            "correct_all": p["correct_isolation_all"][0],
            "single_thruster": p["single_thruster"][0],
            "single_thruster_correct": p["single_thruster_correct"][0],
            "minimal_set": p["minimal_set"][0],
            "isolation_failed": p["isolation_failed"][0],
        }
        for p in r["points"]
    ]


def _plot_fig21(r: dict):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 4.8), layout="constrained")
    ax = fig.subplots()
    pts = [p for p in r["points"] if p["snr"] > 0]
    x = [p["snr"] for p in pts]
    ax.plot(x, [p["mean_extra_suspects"] for p in pts], "o-", label="degrading sensor (detected)")
    ax.plot(
        x,
        [p["mean_extra_suspects_correct"] for p in pts],
        "s--",
        ms=4,
        alpha=0.7,
        label="degrading sensor (correctly isolated)",
    )
    xx = np.linspace(0.05, 10, 200)
    ax.plot(xx, [stuck_off_expected_extra(s, r["pfa"]) for s in xx], "k:", label="approximation")
    ns = r["no_sensor"]["mean_extra_suspects"]
    ax.axhline(ns, color="C3", label=f"no sensor (Fig. 17 model): {ns:.2f}")
    th = r["thesis"]
    ax.axhline(
        th["no_sensor_extra_suspects"],
        color="C3",
        ls="--",
        alpha=0.5,
        label=f"thesis: no sensor ≥ {th['no_sensor_extra_suspects']}",
    )
    ax.axhline(
        th["min_extra_suspects"],
        color="grey",
        ls="--",
        alpha=0.5,
        label="thesis: ≥ 1 (thruster + command sensor)",
    )
    ax.axvline(
        th["single_thruster_snr"],
        color="grey",
        ls=":",
        alpha=0.6,
        label="thesis: SNR ≈ 8 isolates a single thruster",
    )
    ax.set(
        xlabel="temperature sensor SNR (Ton − Toff)/σ_T",
        ylabel="mean extra suspects",
        title=f"{r['thruster']} stuck off, node P(FA) {r['pfa']} (thesis Fig. 21)",
    )
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    return fig
