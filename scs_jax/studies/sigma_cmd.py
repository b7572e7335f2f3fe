"""SPEC §10.3's other reading: exact simulated commands, an uncertain command sensor in
the model. Fig. 20's slope and Fig. 22's MIMU point against the command σ S the model
assumes (`sigma_cmd_sweep`; `scs-jax reproduce sigma-cmd`).

A command σ S in the model alone scales the thruster tests' statistic by
0.0025 / (S² + 0.0025) (`scs_jax.studies.system_pfa`): from S ≈ 0.06 they hardly fire
and the three position tests are left, slope ≈ 3. S is swept, never fitted.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..apps.spacecraft import faults as F
from ..apps.spacecraft.model import spacecraft_model
from ..apps.spacecraft.params import SpacecraftParams
from ..apps.spacecraft.scenarios import sampler
from ..montecarlo import run, wilson
from ._common import cmd_params, point_seed, sim_params
from .accel import BIAS_UNIT, FIG22_BIAS, _expected, _fault_batch, _score, accel_study_model
from .fig20 import (
    FIG20_CHUNK,
    FIG20_PFAS,
    FIG20_QUICK_TRIALS,
    FIG20_TRIALS,
    THESIS_FIG20,
    _fig20_series,
    _slope_se,
)
from .report import dumps, write_report, wrote
from .roc import THESIS_FIG22

__all__ = [
    "SIGMA_CMD_PFA",
    "SIGMA_CMD_QUICK",
    "SIGMA_CMD_SWEEP",
    "THESIS_SIGMA_CMD",
    "sigma_cmd_sweep",
]

SIGMA_CMD_SWEEP = (0.0, 0.02, 0.04, 0.06, 0.08, 0.1)
"""Command σ the model assumes in `sigma_cmd_sweep` (simulated commands exact)."""
SIGMA_CMD_QUICK = (0.0, 0.06)
SIGMA_CMD_PFA = 0.007  # the thesis's node P(FA) of §4.4.4
SIGMA_CMD_ISO_TRIALS, SIGMA_CMD_QUICK_ISO_TRIALS = 1000, 100
THESIS_SIGMA_CMD = {
    "fig20_slope": THESIS_FIG20["slope"],
    "system_pfa_at_0.007": THESIS_FIG20["slope"] * 0.007 + THESIS_FIG20["intercept"],
    "correct_isolation": THESIS_FIG22["mimu"]["correct_isolation"],
    "mean_suspects": THESIS_FIG22["mean_suspects"],
    "pmd_claim": THESIS_FIG22["mimu"]["claim"],
    "source": "§4.4.1 Fig. 20 (its line at node P(FA) 0.007); §4.4.3 Figs. 22–23 (MIMU)",
}


def sigma_cmd_sweep(
    out_dir: str | Path | None = None,
    *,
    trials: int | None = None,
    iso_trials: int | None = None,
    seed: int = 0,
    quick: bool = False,
    sigmas: Sequence[float] | None = None,
    pfas: Sequence[float] = FIG20_PFAS,
    pfa: float = SIGMA_CMD_PFA,
    sigma_cmd_sim: float = 0.0,
    progress: bool = False,
) -> tuple[dict[str, Any], str]:
    """Fig. 20's slope and Fig. 22's MIMU point against the command σ the model assumes.

    For each model σ_cmd S of `sigmas` (`SIGMA_CMD_SWEEP`; quick `SIGMA_CMD_QUICK`) the
    simulator's commands keep σ `sigma_cmd_sim` (0: exact) and the model's command
    sensors get σ S (`cmd_model_sd`). Per S:

    - Fig. 20: `fig20`'s nominal trials (`trials` per node P(FA) of `pfas`, 10,000;
      quick 500; the same keys as `fig20` and at every S), the OLS fit y = slope·x +
      intercept and r², and the slope's 95 % interval ±1.96 s.e. from the points'
      binomial variances (`_slope_se`);
    - the system P(FA) at node P(FA) `pfa` (0.007, the thesis's), Wilson 95 %: Fig. 20's
      point there (or a run of its own when `pfa` is not in `pfas`);
    - Fig. 22's MIMU case at node P(FA) `pfa`: accel_x bias 9 × 0.00212, `iso_trials`
      nominal + faulty trials (1000; quick 100; `fig22`'s keys of `seed`): P(FA), P(MD),
      correct isolation over detected and all faulty trials (Wilson), mean suspects.

    S is a sweep, not fitted. With `out_dir` each finished S is kept in
    `sigma_cmd.partial.json`, and a rerun with the same setting resumes from it.
    Returns (report, text); writes sigma_cmd.json, .csv and .png.
    """
    start = time.perf_counter()
    trials = trials or (FIG20_QUICK_TRIALS if quick else FIG20_TRIALS)
    iso_trials = iso_trials or (SIGMA_CMD_QUICK_ISO_TRIALS if quick else SIGMA_CMD_ISO_TRIALS)
    if trials < 1 or iso_trials < 1:
        raise ValueError(f"trials and iso_trials must be >= 1; got {trials}, {iso_trials}.")
    sigmas = tuple(float(x) for x in (sigmas or (SIGMA_CMD_QUICK if quick else SIGMA_CMD_SWEEP)))
    if not sigmas or not all(math.isfinite(x) and x >= 0 for x in sigmas):
        raise ValueError(f"sigmas must be finite numbers >= 0; got {sigmas}.")
    pfas = tuple(float(p) for p in pfas)
    if not all(0 < p < 1 for p in (*pfas, pfa)) or len(pfas) < 2:
        raise ValueError(f"pfas (two or more) and pfa must lie in (0, 1); got {pfas}, {pfa}.")
    setting = {
        "sigmas_cmd_model": list(sigmas),
        "sigma_cmd_sim": float(sigma_cmd_sim),
        "fig20_trials_per_point": trials,
        "fig20_node_pfas": list(pfas),
        "node_pfa": float(pfa),
        "isolation_trials": [iso_trials, iso_trials],
        "isolation_fault": "accel_x",
        "isolation_bias": FIG22_BIAS,
        "accel_sd": BIAS_UNIT,
        "seed": seed,
        "dtype": "float32",
        "slope_ci": "OLS slope ± 1.96 s.e., s.e. from each point's binomial variance "
        "p̃(1 − p̃)/n, p̃ = (k + 1/2)/(n + 1), through the OLS weights (points independent)",
    }
    partial = None if out_dir is None else Path(out_dir) / "sigma_cmd.partial.json"
    done: dict[str, dict] = {}
    if partial is not None and partial.exists():
        saved = json.loads(partial.read_text())
        if saved.get("setting") == json.loads(dumps(setting, None)):
            done = saved["done"]
    for k, sigma in enumerate(sigmas):
        if str(sigma) in done:
            continue
        if progress:
            print(f"model σ_cmd {sigma:g} ({k + 1}/{len(sigmas)})", flush=True)
        done[str(sigma)] = _sigma_cmd_point(sigma, setting, progress)
        if partial is not None:
            partial.parent.mkdir(parents=True, exist_ok=True)
            blob = {"setting": setting, "done": done}
            partial.write_text(dumps(blob, None))
    rows = [done[str(x)] for x in sigmas]
    th = THESIS_SIGMA_CMD
    report: dict[str, Any] = {
        "study": "sigma_cmd",
        "thesis": th,
        "setting": setting,
        "rows": rows,
        # A statement about the measured curve, not a fit: the S whose interval holds 2.9.
        "thesis_slope_within_ci": [
            r["sigma_cmd_model"]
            for r in rows
            if r["fig20"]["slope_ci"][0] <= th["fig20_slope"] <= r["fig20"]["slope_ci"][1]
        ],
    }
    report["runtime_s"] = time.perf_counter() - start
    text = _sigma_cmd_text(report)
    if out_dir is not None:
        paths = write_report(
            report, "sigma_cmd", out_dir, rows=_sigma_cmd_rows, plot=_plot_sigma_cmd
        )
        partial.unlink(missing_ok=True)
        text += wrote(paths)
    return report, text


def _sigma_cmd_point(sigma: float, setting: dict, progress: bool) -> dict[str, Any]:
    """One model σ_cmd of `sigma_cmd_sweep`: Fig. 20's series and Fig. 22's MIMU point."""
    t0 = time.perf_counter()
    seed, pfa, pfas = setting["seed"], setting["node_pfa"], tuple(setting["fig20_node_pfas"])
    params = cmd_params(SpacecraftParams(accel_sd=BIAS_UNIT), setting["sigma_cmd_sim"], sigma)
    f20 = _fig20_series(
        params, pfas, setting["fig20_trials_per_point"], seed, FIG20_CHUNK, progress
    )
    se = _slope_se(f20["points"])
    slope = f20["fit"]["slope"]
    at = [p for p in f20["points"] if math.isclose(p["pfa"], pfa)]
    if at:
        k, n = at[0]["false_alarms"], at[0]["trials"]
    else:
        model = spacecraft_model(params)
        t = run(
            model,
            sampler(model, sim_params(params), F.no_fault(setting["fig20_trials_per_point"])),
            setting["fig20_trials_per_point"],
            seed=point_seed(seed, len(pfas)),
            chunk_size=FIG20_CHUNK,
            candidates=["gps"],
            pfa=pfa,
            progress=progress,
        )
        k, n = t.false_alarms, t.nominal
    p, lo, hi = wilson(k, n)
    n_iso = setting["isolation_trials"][0]
    model = accel_study_model(params, gps_to_accel=True)
    sim = sim_params(params)
    sample = sampler(model, sim, _fault_batch(sim, n_iso, "accel_x", FIG22_BIAS))
    m = _score(model, sample, n_iso, seed, pfa=pfa, progress=progress)
    keep = (
        "trials",
        "pfa",
        "pmd",
        "fom",
        "correct_isolation_detected",
        "correct_isolation_all",
        "mean_suspects",
        "mean_extra_suspects",
        "isolation_failed",
    )
    return {
        "sigma_cmd_model": sigma,
        "sigma_cmd_sim": setting["sigma_cmd_sim"],
        "fig20": {
            **f20["fit"],
            "slope_se": se,
            "slope_ci": [slope - 1.96 * se, slope + 1.96 * se],
            "points": [
                {k_: v for k_, v in pt.items() if k_ != "predicted"} for pt in f20["points"]
            ],
        },
        "system_pfa": {"node_pfa": pfa, "false_alarms": k, "trials": n, "value": p, "ci": [lo, hi]},
        "isolation": {
            "node_pfa": pfa,
            **{key: m[key] for key in keep if key in m},
            "expected": _expected(params, FIG22_BIAS, pfa, True),
        },
        "runtime_s": time.perf_counter() - t0,
    }


def _sigma_cmd_text(r: dict) -> str:
    s, th = r["setting"], r["thesis"]
    lines = [
        "SPEC §10.3, the command sensor's σ in the model (simulated commands σ "
        f"{s['sigma_cmd_sim']:g}): Fig. 20 ({s['fig20_trials_per_point']} nominal trials per "
        f"point) and Fig. 22's MIMU accel_x bias at node P(FA) {s['node_pfa']:g} "
        f"({s['isolation_trials'][0]} + {s['isolation_trials'][1]} trials), seed {s['seed']}",
        " model σ_cmd | slope [95 % CI]        | intercept | r²     | system P(FA) @ "
        f"{s['node_pfa']:g} [95 % CI] | P(MD)  | correct/det [95 % CI]  | suspects",
    ]
    for row in r["rows"]:
        f, sp, iso = row["fig20"], row["system_pfa"], row["isolation"]
        c = iso["correct_isolation_detected"]
        lines.append(
            f"   {row['sigma_cmd_model']:<9g} | {f['slope']:5.2f} [{f['slope_ci'][0]:5.2f}, "
            f"{f['slope_ci'][1]:5.2f}] | {f['intercept']:+.5f} | {f['r2']:.4f} | "
            f"{sp['value']:.4f} [{sp['ci'][0]:.4f}, {sp['ci'][1]:.4f}]       | "
            f"{iso['pmd'][0]:.4f} | {c[0]:6.1%} [{c[1]:.1%}, {c[2]:.1%}] | "
            f"{iso['mean_suspects']:.2f}"
        )
    lines += [
        f"thesis: slope {th['fig20_slope']}, system P(FA) at 0.007 "
        f"{th['system_pfa_at_0.007']:.4f} (its Fig. 20 line), correct isolation "
        f"{th['correct_isolation'][0]:.1%}–{th['correct_isolation'][1]:.1%} (MIMU), "
        f"≈ {th['mean_suspects']} suspects",
        "model σ_cmd whose slope interval holds 2.9: "
        + (", ".join(f"{x:g}" for x in r["thesis_slope_within_ci"]) or "none"),
        f"runtime {r['runtime_s']:.1f} s",
    ]
    return "\n".join(lines)


def _sigma_cmd_rows(r: dict) -> list[dict]:
    out = []
    for row in r["rows"]:
        f, sp, iso = row["fig20"], row["system_pfa"], row["isolation"]
        out.append(
            {
                "sigma_cmd_model": row["sigma_cmd_model"],
                "sigma_cmd_sim": row["sigma_cmd_sim"],
                "slope": f["slope"],
                "slope_se": f["slope_se"],
                "slope_ci_lo": f["slope_ci"][0],
                "slope_ci_hi": f["slope_ci"][1],
                "intercept": f["intercept"],
                "r2": f["r2"],
                "node_pfa": sp["node_pfa"],
                "system_pfa": sp["value"],
                "system_pfa_lo": sp["ci"][0],
                "system_pfa_hi": sp["ci"][1],
                "iso_pfa": iso["pfa"][0],
                "iso_pmd": iso["pmd"][0],
                "correct_detected": iso["correct_isolation_detected"][0],
                "correct_detected_lo": iso["correct_isolation_detected"][1],
                "correct_detected_hi": iso["correct_isolation_detected"][2],
                "correct_all": iso["correct_isolation_all"][0],
                "mean_suspects": iso["mean_suspects"],
            }
        )
    return out


def _plot_sigma_cmd(r: dict):
    from matplotlib.figure import Figure

    th = r["thesis"]
    x = np.array([row["sigma_cmd_model"] for row in r["rows"]])
    fig = Figure(figsize=(13, 4.2), layout="constrained")
    slope_ax, pfa_ax, iso_ax = fig.subplots(1, 3)

    def band(ax, values, label, fmt="o-"):
        v = np.array([a[0] for a in values])
        ax.plot(x, v, fmt, label=label)
        ax.fill_between(x, [a[1] for a in values], [a[2] for a in values], alpha=0.25)

    f = [row["fig20"] for row in r["rows"]]
    band(slope_ax, [(a["slope"], *a["slope_ci"]) for a in f], "ours, 95 % CI")
    slope_ax.axhline(th["fig20_slope"], color="r", ls="--", label=f"thesis {th['fig20_slope']}")
    slope_ax.set(ylabel="system / node P(FA) slope", title="Fig. 20 slope")
    sp = [row["system_pfa"] for row in r["rows"]]
    band(pfa_ax, [(a["value"], *a["ci"]) for a in sp], "ours, Wilson 95 %")
    pfa_ax.axhline(th["system_pfa_at_0.007"], color="r", ls="--", label="thesis (its Fig. 20 line)")
    pfa_ax.set(ylabel="system P(FA)", title=f"system P(FA) at node P(FA) {sp[0]['node_pfa']:g}")
    iso = [row["isolation"] for row in r["rows"]]
    band(iso_ax, [a["correct_isolation_detected"] for a in iso], "correct isolation, of detected")
    iso_ax.plot(
        x, [a["correct_isolation_all"][0] for a in iso], "x--", alpha=0.7, label="of all faulty"
    )
    iso_ax.axhspan(*th["correct_isolation"], color="r", alpha=0.12, label="thesis range (MIMU)")
    sus = iso_ax.twinx()
    sus.plot(x, [a["mean_suspects"] for a in iso], "s:", color="grey")
    sus.axhline(th["mean_suspects"], color="grey", lw=0.8, ls="--")
    sus.set_ylabel("mean suspects (grey squares; thesis ≈ 8, dashed)")
    iso_ax.set(ylabel="correct isolation", title="Fig. 22 MIMU accel_x bias, node P(FA) 0.007")
    s = r["setting"]
    fig.suptitle(
        f"Command σ assumed by the model, simulated commands σ {s['sigma_cmd_sim']:g} "
        f"(SPEC §10.3); {s['fig20_trials_per_point']} trials per Fig. 20 point, "
        f"{s['isolation_trials'][0]} + {s['isolation_trials'][1]} for the isolation point"
    )
    for ax in (slope_ax, pfa_ax, iso_ax):
        ax.set_xlabel("model σ_cmd")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    return fig
