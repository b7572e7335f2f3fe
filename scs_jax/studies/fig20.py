"""Fig. 20 of thesis §4.4.1: system-level P(FA) against node-level P(FA), nominal trials.

    report, text = fig20("results")

Returns its JSON report (also written to `out_dir/fig20.json`, with a CSV and, when
matplotlib is installed, a PNG) and the printed text, ours beside the thesis's and the
analytic prediction of `scs_jax.studies.system_pfa` (which explains why our slope is
≈ 14.6 against the thesis's 2.9 with exact commands). Trials come from the simulator
(`scenarios.sampler`) and are diagnosed in chunks of a fixed size, so each (model,
chunk) shape compiles once; a quick run and a full run share their compiled kernels.
`scs_jax.studies.sigma_cmd` sweeps the command σ the model alone assumes.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..apps.spacecraft import faults as F
from ..apps.spacecraft.model import spacecraft_model
from ..apps.spacecraft.params import SpacecraftParams
from ..apps.spacecraft.scenarios import sampler
from ..diagnosis import diagnose
from ..montecarlo import run, trial_keys, wilson
from ._common import cmd_params, fit, point_seed, sim_params
from .report import write_report, wrote
from .system_pfa import nominal_test_structure, predicted_system_pfa

__all__ = ["FIG20_CMD_SDS", "FIG20_PFAS", "THESIS_FIG20", "fig20"]

FIG20_PFAS = (0.0005, *(round(0.001 * k, 3) for k in range(1, 11)))
"""Node P(FA) of Fig. 20: 0.0005 and 0.001 … 0.01 (P(FA) = 0 is not a valid input)."""
FIG20_CMD_SDS = (0.0, 0.01, 0.1, 0.5)
"""σ of the command read-back for the sensitivity of SPEC §10.3 (0 is the thesis's)."""
FIG20_TRIALS, FIG20_QUICK_TRIALS, FIG20_CHUNK = 10_000, 500, 500
THESIS_FIG20 = {
    "slope": 2.9,
    "intercept": 0.00015,
    "r2": 0.99,
    "r2_printed": 0.9895,
    "trials_per_point": 10_000,
    "source": "§4.4.1, Fig. 20",
}


def _fig20_series(
    params: SpacecraftParams, pfas, trials: int, seed: int, chunk: int, progress: bool
) -> dict[str, Any]:
    """One cmd_sd: Monte Carlo system P(FA) at every node P(FA), fit, structure, prediction."""
    model = spacecraft_model(params)
    sample = sampler(model, sim_params(params), F.no_fault(trials))
    points = []
    for i, pfa in enumerate(pfas):
        t0 = time.perf_counter()
        # Detection is all this study needs: one cheap candidate keeps isolation small.
        t = run(
            model,
            sample,
            trials,
            seed=point_seed(seed, i),
            chunk_size=chunk,
            candidates=["gps"],
            pfa=pfa,
            progress=progress,
        )
        p, lo, hi = wilson(t.false_alarms, t.nominal)
        points.append(
            {
                "pfa": pfa,
                "trials": t.nominal,
                "false_alarms": t.false_alarms,
                "system_pfa": p,
                "ci": [lo, hi],
                "ratio": p / pfa,
                "runtime_s": time.perf_counter() - t0,
            }
        )
    # Structure from one chunk of nominal trials at the middle P(FA) point.
    keys = trial_keys(point_seed(seed, len(pfas) // 2), min(chunk, trials))
    trials_0 = sample(keys, np.arange(keys.shape[0]))
    nodes = diagnose(model, trials_0.readings, pfa=0.005, candidates=["gps"]).nodes
    structure = nominal_test_structure(model, nodes)
    predicted = [predicted_system_pfa(p, structure["n_plain"], structure["n_nested"]) for p in pfas]
    for pt, pr in zip(points, predicted, strict=True):
        pt["predicted"] = pr
    x = [pt["pfa"] for pt in points]
    return {
        "cmd_sd": params.cmd_sd,
        "fit": fit(x, [pt["system_pfa"] for pt in points]),
        "predicted_fit": fit(x, predicted),
        "structure": structure,
        "points": points,
    }


def _slope_se(points: Sequence[dict]) -> float:
    """Standard error of the OLS slope over Fig. 20 points from their binomial variances.

    The points are independent (fresh trials each), so Var(slope) = Σ wᵢ² Var(yᵢ) with
    the OLS weights wᵢ = (xᵢ − x̄) / Σ (x − x̄)² and Var(yᵢ) = p̃ (1 − p̃) / n, p̃ = (k + ½) /
    (n + 1) (never 0, so a point without false alarms still counts).
    """
    x = np.array([p["pfa"] for p in points], float)
    k = np.array([p["false_alarms"] for p in points], float)
    n = np.array([p["trials"] for p in points], float)
    pt = (k + 0.5) / (n + 1)
    w = (x - x.mean()) / np.sum((x - x.mean()) ** 2)
    return float(np.sqrt(np.sum(w**2 * pt * (1 - pt) / n)))


def fig20(
    out_dir: str | Path | None = None,
    *,
    trials: int | None = None,
    seed: int = 0,
    quick: bool = False,
    pfas: Sequence[float] = FIG20_PFAS,
    cmd_sds: Sequence[float] = FIG20_CMD_SDS,
    sigma_cmd_model: float = 0.0,
    sigma_cmd_sim: float = 0.0,
    progress: bool = False,
) -> tuple[dict[str, Any], str]:
    """System-level P(FA) against node-level P(FA) (thesis §4.4.1, Fig. 20).

    Nominal trials only (no fault, all 11 thrusters ON), the same node P(FA) at every
    node, `trials` trials per point (10,000; quick 500), fresh trials per point (the
    same trials across the command σ's). The headline has the command read-back σ
    `sigma_cmd_sim` in the simulator and `sigma_cmd_model` in the model (SPEC §10.3;
    both 0 by default, the thesis's exact commands). `cmd_sds` are the sensitivity with
    the two σ's *equal* (simulated and modelled; 0 always included), each with its own
    fit; `sigma_cmd_sweep` varies the model's alone. The analytic prediction comes from
    `nominal_test_structure` and `predicted_system_pfa`; it assumes every test is χ²
    under H0, so it holds only when the two σ's are equal (`prediction.valid`).

    Returns (report, text); the report has slope, its binomial standard error slope_se,
    intercept, r2 (the headline), sigma_cmd_model, sigma_cmd_sim, thesis, points (each
    with system_pfa, its Wilson CI and the prediction), prediction, structure,
    sensitivity, trials, runtime_s.
    """
    start = time.perf_counter()
    trials = trials or (FIG20_QUICK_TRIALS if quick else FIG20_TRIALS)
    if trials < 1:
        raise ValueError(f"trials must be >= 1; got {trials}.")
    pfas = tuple(float(p) for p in pfas)
    if not all(0 < p < 1 for p in pfas) or len(pfas) < 2:
        raise ValueError(f"pfas must be at least two values in (0, 1); got {pfas}.")
    cmd_sds = tuple(float(c) for c in cmd_sds)
    if 0.0 not in cmd_sds:
        cmd_sds = (0.0, *cmd_sds)
    sim, believed = float(sigma_cmd_sim), float(sigma_cmd_model)
    base = SpacecraftParams()
    series = {
        c: _fig20_series(cmd_params(base, c, c), pfas, trials, seed, FIG20_CHUNK, progress)
        for c in cmd_sds
    }
    if sim == believed and sim in series:
        head = series[sim]
    else:
        head_params = cmd_params(base, sim, believed)
        head = _fig20_series(head_params, pfas, trials, seed, FIG20_CHUNK, progress)
    s = head["structure"]
    report: dict[str, Any] = {
        "study": "fig20",
        **head["fit"],
        "slope_se": _slope_se(head["points"]),
        "thesis": THESIS_FIG20,
        "cmd_sd": sim,
        "sigma_cmd_model": believed,
        "sigma_cmd_sim": sim,
        "trials": trials,
        "seed": seed,
        "points": head["points"],
        "prediction": {
            **head["predicted_fit"],
            "formula": "1 - (1-p)^n_plain * (1 - q(p))^n_nested, q = nested_pair_pfa",
            "n_plain": s["n_plain"],
            "n_nested": s["n_nested"],
            "ratio_at_smallest_pfa": head["points"][0]["predicted"] / pfas[0],
            "valid": sim == believed,
        },
        "counterfactual_slopes": {
            "three_dof2_tests_only": fit(pfas, [predicted_system_pfa(p, 3, 0) for p in pfas])[
                "slope"
            ],
            "axis_tests_only_no_thruster_tests": fit(
                pfas, [predicted_system_pfa(p, 0, 3) for p in pfas]
            )["slope"],
        },
        "structure": s,
        "sensitivity": [
            {
                "cmd_sd": c,
                **series[c]["fit"],
                "predicted_slope": series[c]["predicted_fit"]["slope"],
                "max_abs_corr_between_groups": series[c]["structure"][
                    "max_abs_corr_between_groups"
                ],
                "n_independent": series[c]["structure"]["n_independent"],
                "system_pfa": [pt["system_pfa"] for pt in series[c]["points"]],
            }
            for c in cmd_sds
        ],
        "sensitivity_points": {str(c): series[c]["points"] for c in cmd_sds},
    }
    report["runtime_s"] = time.perf_counter() - start
    text = _fig20_text(report)
    if out_dir is not None:
        text += wrote(write_report(report, "fig20", out_dir, rows=_fig20_rows, plot=_plot_fig20))
    return report, text


def _fig20_text(r: dict) -> str:
    th, pr, s = r["thesis"], r["prediction"], r["structure"]
    lines = [
        f"Fig. 20 (thesis §4.4.1): system P(FA) vs node P(FA); nominal trials, "
        f"{r['trials']} per point, command σ simulated {r['sigma_cmd_sim']:g}, modelled "
        f"{r['sigma_cmd_model']:g}",
        " node P(FA) | system P(FA)  [95 % CI]          | predicted | thesis 2.9x+0.00015",
    ]
    for p in r["points"]:
        lines.append(
            f"   {p['pfa']:.4f}   | {p['system_pfa']:.4f}  [{p['ci'][0]:.4f}, {p['ci'][1]:.4f}]"
            f"   |  {p['predicted']:.4f}   |  {th['slope'] * p['pfa'] + th['intercept']:.4f}"
        )
    lines += [
        f"fit, ours:       y = {r['slope']:.2f} x + {r['intercept']:.5f}, r² = {r['r2']:.4f}"
        f" (slope s.e. {r['slope_se']:.2f})",
        f"prediction:      y = {pr['slope']:.2f} x + {pr['intercept']:.5f}, r² = {pr['r2']:.4f}"
        f"  ({pr['n_plain']} plain tests + {pr['n_nested']} nested pairs)",
        f"thesis:          y = {th['slope']} x + {th['intercept']}, r² = {th['r2_printed']}",
        f"structure: {s['n_tested']} node tests ({_by_dof(s['tested'])}); "
        f"{len(s['duplicates'])} pairs test the same statistic ({_pairs(s['duplicates'], ' = ')});"
        f" {s['n_nested']} dof-1 tests are nested in dof-2 ones ({_nested(s['nested'])}) -> "
        f"{s['n_independent']} independent test groups",
        f"three independent dof-2 tests alone would give slope "
        f"{r['counterfactual_slopes']['three_dof2_tests_only']:.2f}; the axis tests without the"
        f" thruster tests {r['counterfactual_slopes']['axis_tests_only_no_thruster_tests']:.2f}",
        "sensitivity to the command read-back σ, simulated = modelled (SPEC §10.3):",
    ]
    for row in r["sensitivity"]:
        lines.append(
            f"  cmd_sd = {row['cmd_sd']:<5} slope {row['slope']:6.2f}, intercept "
            f"{row['intercept']:+.5f}, r² {row['r2']:.4f} (prediction under independence "
            f"{row['predicted_slope']:.2f}; max |corr| between groups "
            f"{row['max_abs_corr_between_groups']:.2f})"
        )
    lines.append(f"runtime {r['runtime_s']:.1f} s")
    return "\n".join(lines)


def _by_dof(tested: dict[str, int]) -> str:
    groups: dict[int, list[str]] = {}
    for name, dof in tested.items():
        groups.setdefault(dof, []).append(name)
    return "; ".join(f"dof {k}: {' '.join(v)}" for k, v in sorted(groups.items()))


def _pairs(classes: list[list[str]], sep: str) -> str:
    shown = ", ".join(sep.join(c) for c in classes[:3])
    return shown + (", …" if len(classes) > 3 else "")


def _nested(pairs: list) -> str:
    return ", ".join(f"{' '.join(a)} in {' '.join(b)}" for a, b in pairs)


def _head_in_sensitivity(r: dict) -> bool:
    sim = r["sigma_cmd_sim"]
    return sim == r["sigma_cmd_model"] and str(sim) in r["sensitivity_points"]


def _fig20_rows(r: dict) -> list[dict]:
    th = r["thesis"]
    series = [(c, float(c), pts) for c, pts in r["sensitivity_points"].items()]
    if not _head_in_sensitivity(r):
        series.append((r["sigma_cmd_sim"], r["sigma_cmd_model"], r["points"]))
    return [
        {
            "cmd_sd": c,
            "cmd_model_sd": m,
            "node_pfa": p["pfa"],
            "trials": p["trials"],
            "false_alarms": p["false_alarms"],
            "system_pfa": p["system_pfa"],
            "ci_lo": p["ci"][0],
            "ci_hi": p["ci"][1],
            "predicted": p["predicted"],
            "thesis_line": th["slope"] * p["pfa"] + th["intercept"],
        }
        for c, m, pts in series
        for p in pts
    ]


def _plot_fig20(r: dict):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 4.8), layout="constrained")
    ax = fig.subplots()
    x = np.array([p["pfa"] for p in r["points"]])
    y = np.array([p["system_pfa"] for p in r["points"]])
    err = np.array(
        [[yy - p["ci"][0], p["ci"][1] - yy] for yy, p in zip(y, r["points"], strict=True)]
    ).T
    label = f"ours, σ_cmd sim {r['sigma_cmd_sim']:g} / model {r['sigma_cmd_model']:g}"
    ax.errorbar(x, y, yerr=err, fmt="o", capsize=3, label=f"{label} ({r['trials']}/pt)")
    xx = np.linspace(0, x.max(), 50)
    ax.plot(
        xx,
        r["slope"] * xx + r["intercept"],
        "-",
        label=f"fit y = {r['slope']:.2f}x + {r['intercept']:.4f}, r² = {r['r2']:.3f}",
    )
    ax.plot(x, [p["predicted"] for p in r["points"]], "k:", label="analytic prediction")
    th = r["thesis"]
    ax.plot(
        xx,
        th["slope"] * xx + th["intercept"],
        "r--",
        label=f"thesis y = {th['slope']}x + {th['intercept']}",
    )
    for c, pts in r["sensitivity_points"].items():
        if not (_head_in_sensitivity(r) and float(c) == r["sigma_cmd_sim"]):
            ax.plot(
                x,
                [p["system_pfa"] for p in pts],
                ".-",
                alpha=0.5,
                lw=0.8,
                label=f"σ_cmd sim = model = {c}",
            )
    ax.set(
        xlabel="node (input) P(FA)",
        ylabel="system P(FA)",
        title="System-level P(FA), nominal trials (thesis Fig. 20)",
    )
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    return fig
