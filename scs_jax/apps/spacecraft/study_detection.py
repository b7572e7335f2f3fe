"""Detection and resolution studies of thesis §4.4 on the spacecraft: Figs. 20, 21 and
the noise-free validation.

    report, text = fig20("results")       # system P(FA) vs node P(FA) (§4.4.1)
    report, text = fig21("results")       # degrading temperature sensor (§4.4.2)
    report, text = noise_free("results")  # every single fault at tiny noise (§4.4)

Each returns its JSON report (also written to `out_dir/<name>.json`, with a CSV and,
when matplotlib is installed, a PNG) and the printed text, ours beside the thesis's.
Trials come from the simulator (`scenarios.sampler`) and are diagnosed in chunks of a
fixed size, so each (model, chunk) shape compiles once; a quick run and a full run
share their compiled kernels.

**Fig. 20, analytically.** In a nominal trial (all thrusters ON, commands exact,
SPEC §10.3) the Fig. 16 model tests 28 nodes:

- c_i (command node): cmd_i and (T_i − Toff)/(Ton − Toff), dof 1;
- T_i (temperature node): temp_i and Toff + (Ton − Toff)·cmd_i, dof 1;
- a_k (acceleration): accel_k, ΣF/m and 2(r_k − r0 − v0 dt)/dt² from the GPS, dof 2;
- r_k (position): gps_k and r0 + v0 dt + accel_k dt²/2, dof 1.

Force nodes hold one value (the dynamics have no reverse relation). c_i's and T_i's
statistics are the same number, ((temp_i − Toff − (Ton − Toff) cmd_i) / σ)², for any
σ_cmd: a two-value node is scale-invariant. r_k is *nested* in a_k: in whitened
coordinates r_k's residual direction is orthogonal to a_k's mean direction, so
D_a = D_r + H with H ~ χ²₁ independent of D_r. With exact commands the 11 thruster
tests see only temperature noise and the three axes see disjoint noise (the y and z
thrust noises are uncorrelated: Σ d_y d_z = 0 over thrusters 4–11), so

    P_sys(p) = 1 − (1 − p)^11 · (1 − q(p))^3,   q(p) = P(D_r > t₁ or D_r + H > t₂)

with t_k = χ²⁻¹(1 − p | k) (`predicted_system_pfa`). q(p) ≈ 1.6 p, so the slope is
≈ 11 + 3 · 1.6 ≈ 16 at small p (14.6 fitted over 0.0005–0.01, the curve bends):
about five times the thesis's 2.9, which is what *three* independent tests would
give. `nominal_test_structure` checks these claims on the simulated trials.

A command σ S in the *model* alone (`cmd_model_sd`, commands simulated exact; SPEC
§10.3's other reading) scales the thruster tests' statistic by 0.0025 / (S² + 0.0025):
from S ≈ 0.06 they hardly fire and the three position tests are left, slope ≈ 3
(`sigma_cmd_sweep`).
"""

from __future__ import annotations

import csv
import json
import math
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from scipy import integrate, optimize, stats

from ...engine import Diagnosis, NodeStats, diagnose
from ...model import CompiledModel
from ...montecarlo import Tally, Trials, metrics, run, tally, trial_keys, wilson
from ...suspensions import candidate_masks
from . import faults as F
from .model import spacecraft_model
from .params import AXES, N_THRUSTERS, THRUSTER_NAMES, SpacecraftParams
from .scenarios import sampler
from .study_isolation import (
    BIAS_UNIT,
    FIG22_BIAS,
    THESIS_FIG22,
    _cmd_params,
    _expected,
    _fault_batch,
    _score,
    _sim_params,
    accel_study_model,
)

__all__ = [
    "FIG20_CMD_SDS",
    "FIG20_PFAS",
    "FIG21_SNRS",
    "SIGMA_CMD_SWEEP",
    "THESIS_FIG20",
    "THESIS_FIG21",
    "fig20",
    "fig21",
    "nested_pair_pfa",
    "noise_free",
    "noise_free_markdown",
    "nominal_test_structure",
    "predicted_system_pfa",
    "sigma_cmd_sweep",
    "stuck_off_expected_extra",
]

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

NOISE_FREE_SCALE, NOISE_FREE_PFA, NOISE_FREE_CHUNK = 1e-6, 1e-6, 64
NOISE_FREE_BIAS = {"cmd": 0.5, "temp": 50.0, "accel": 9 * 0.00212, "gps": 5.0}
"""Biases of the noise-free study: command read-back 0.5, temperature 50 K,
accelerometer 9 × 0.00212 m/s² (§4.4.3's fault), GPS 5 m."""


# ---------------------------------------------------------------------------------
# shared machinery


def _point_seed(seed: int, *index: int) -> int:
    """An independent, reproducible seed for one study point."""
    return int(np.random.SeedSequence([seed, *index]).generate_state(1)[0])


def _chunks(
    model: CompiledModel,
    sample: Callable[[jax.Array, np.ndarray], Trials],
    n_trials: int,
    *,
    seed: int,
    chunk: int,
    **diagnose_kwargs: Any,
) -> Iterator[tuple[Diagnosis, np.ndarray]]:
    """(diagnosis, faulty) per chunk, drawn as `montecarlo.run` draws them (trial t from
    key t of `trial_keys(seed, n_trials)`). Every chunk is padded to `chunk` rows, so a
    small run reuses the kernels of a large one; padded rows are dropped."""
    keys = trial_keys(seed, n_trials)
    for start in range(0, n_trials, chunk):
        n = min(chunk, n_trials - start)
        index = np.minimum(np.arange(start, start + chunk), start + n - 1)
        trials = sample(keys[index], index)
        diag = diagnose(model, trials.readings, params=trials.params, **diagnose_kwargs)
        yield jax.tree.map(lambda a, n=n: a[:n], diag), np.asarray(trials.faulty)[:n]


def _fit(x: Sequence[float], y: Sequence[float]) -> dict[str, float]:
    """Ordinary least-squares line y = slope·x + intercept and its r²."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    slope, intercept = np.polyfit(x, y, 1)
    res = y - (slope * x + intercept)
    ss = np.sum((y - y.mean()) ** 2)
    return {
        "slope": float(slope),
        "intercept": float(intercept),
        "r2": float(1 - np.sum(res**2) / ss) if ss > 0 else math.nan,
    }


def _json_default(x: Any) -> Any:
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON serialisable: {type(x)}")


def _write(report: dict, name: str, out_dir, rows: list[dict], plot) -> list[Path]:
    """out_dir/name.json, .csv and (with matplotlib) .png; returns the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stem = out / name
    paths = [stem.with_suffix(".json"), stem.with_suffix(".csv")]
    paths[0].write_text(json.dumps(report, indent=2, default=_json_default) + "\n")
    with paths[1].open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    try:
        fig = plot(report)
    except ImportError:
        return paths
    fig.savefig(stem.with_suffix(".png"), dpi=120)
    return [*paths, stem.with_suffix(".png")]


# ---------------------------------------------------------------------------------
# Fig. 20: system-level P(FA)


def nested_pair_pfa(pfa: float) -> float:
    """P(false alarm) of a dof-1 test nested in a dof-2 test at node P(FA) `pfa`.

    With G, H independent χ²₁ (G = D_r, G + H = D_a), t₁ = χ²⁻¹(1 − pfa | 1),
    t₂ = χ²⁻¹(1 − pfa | 2): P(G > t₁ or G + H > t₂) = pfa + ∫₀^t₁ f₁(g) S₁(t₂ − g) dg.
    """
    t1, t2 = stats.chi2.isf(pfa, 1), stats.chi2.isf(pfa, 2)
    inner, _ = integrate.quad(lambda g: stats.chi2.pdf(g, 1) * stats.chi2.sf(t2 - g, 1), 0, t1)
    return float(pfa + inner)


def predicted_system_pfa(pfa: float, n_plain: int = N_THRUSTERS, n_nested: int = 3) -> float:
    """System P(FA) of `n_plain` independent node tests and `n_nested` independent nested
    pairs, each at node P(FA) `pfa`: 1 − (1 − pfa)^n_plain · (1 − q)^n_nested.

    The Fig. 16 model with exact commands: 11 thruster tests (c_i ≡ T_i) and 3 axes
    (r_k nested in a_k). See the module docstring.
    """
    q = nested_pair_pfa(pfa) if n_nested else 0.0
    return float(1 - (1 - pfa) ** n_plain * (1 - q) ** n_nested)


def nominal_test_structure(model: CompiledModel, nodes: NodeStats) -> dict[str, Any]:
    """Which nodes a set of nominal trials tests, and how their tests depend on each other.

    Args:
        nodes: NodeStats of nominal trials, [n_trials, n_nodes] each (`Diagnosis.nodes`).

    Returns a dict: `tested` {node: dof} (nodes with ≥ 2 values in every trial);
    `duplicates`, classes of tested nodes whose statistics are equal in every trial
    (relative 1e-3); `nested`, pairs [dof-1 class, dof-2 class] where D₂ − D₁ ≥ 0 in
    every trial and behaves as a χ²₁ independent of D₁ (|corr| < 0.2, mean within 0.3
    of 1); `n_plain` and `n_nested`, the counts `predicted_system_pfa` takes;
    `max_abs_corr_between_groups`, the largest correlation of the statistics of two
    different groups (0 if the groups are independent, up to sampling noise).
    """
    dof = np.asarray(nodes.dof)
    d = np.asarray(nodes.statistic, dtype=float)
    names = model.node_names
    tested = [k for k in range(len(names)) if np.all(dof[:, k] >= 1)]
    classes: list[list[int]] = []
    for k in tested:
        for cls in classes:
            j = cls[0]
            if dof[0, j] == dof[0, k] and np.allclose(d[:, k], d[:, j], rtol=1e-3, atol=1e-6):
                cls.append(k)
                break
        else:
            classes.append([k])
    nested, used = [], set()
    for a, big in enumerate(classes):
        if dof[0, big[0]] != 2:
            continue
        for b, small in enumerate(classes):
            if b in used or dof[0, small[0]] != 1:
                continue
            diff = d[:, big[0]] - d[:, small[0]]
            if np.all(diff >= -1e-3 * (1 + d[:, big[0]])) and d.shape[0] > 2:
                corr = float(np.corrcoef(diff, d[:, small[0]])[0, 1])
                if abs(corr) < 0.2 and abs(diff.mean() - 1) < 0.3:
                    nested.append((b, a))
                    used.update((a, b))
                    break
    groups = [[c] for i, c in enumerate(classes) if i not in used]
    groups += [[classes[b], classes[a]] for b, a in nested]
    reps = [g[0][0] for g in groups]  # one statistic per group
    corr = np.corrcoef(d[:, reps].T) if len(reps) > 1 and d.shape[0] > 2 else np.eye(1)
    off = np.abs(corr - np.diag(np.diag(corr)))
    label = lambda cls: [names[k] for k in cls]  # noqa: E731
    return {
        "tested": {names[k]: int(dof[0, k]) for k in tested},
        "n_tested": len(tested),
        "duplicates": [label(c) for c in classes if len(c) > 1],
        "nested": [[label(classes[b]), label(classes[a])] for b, a in nested],
        "n_plain": len(classes) - 2 * len(nested),
        "n_nested": len(nested),
        "n_independent": len(groups),
        "max_abs_corr_between_groups": float(np.nanmax(off)) if off.size else 0.0,
    }


def _fig20_series(
    params: SpacecraftParams, pfas, trials: int, seed: int, chunk: int, progress: bool
) -> dict[str, Any]:
    """One cmd_sd: Monte Carlo system P(FA) at every node P(FA), fit, structure, prediction."""
    model = spacecraft_model(params)
    sample = sampler(model, _sim_params(params), F.no_fault(trials))
    points = []
    for i, pfa in enumerate(pfas):
        t0 = time.perf_counter()
        # Detection is all this study needs: one cheap candidate keeps isolation small.
        t = run(
            model,
            sample,
            trials,
            seed=_point_seed(seed, i),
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
    keys = trial_keys(_point_seed(seed, len(pfas) // 2), min(chunk, trials))
    trials_0 = sample(keys, np.arange(keys.shape[0]))
    nodes = diagnose(model, trials_0.readings, pfa=0.005, candidates=["gps"]).nodes
    structure = nominal_test_structure(model, nodes)
    predicted = [predicted_system_pfa(p, structure["n_plain"], structure["n_nested"]) for p in pfas]
    for pt, pr in zip(points, predicted, strict=True):
        pt["predicted"] = pr
    x = [pt["pfa"] for pt in points]
    return {
        "cmd_sd": params.cmd_sd,
        "fit": _fit(x, [pt["system_pfa"] for pt in points]),
        "predicted_fit": _fit(x, predicted),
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
        c: _fig20_series(_cmd_params(base, c, c), pfas, trials, seed, FIG20_CHUNK, progress)
        for c in cmd_sds
    }
    if sim == believed and sim in series:
        head = series[sim]
    else:
        head_params = _cmd_params(base, sim, believed)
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
            "three_dof2_tests_only": _fit(pfas, [predicted_system_pfa(p, 3, 0) for p in pfas])[
                "slope"
            ],
            "axis_tests_only_no_thruster_tests": _fit(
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
        paths = _write(report, "fig20", out_dir, _fig20_rows(report), _plot_fig20)
        text += "\n  wrote " + ", ".join(str(p) for p in paths)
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


# ---------------------------------------------------------------------------------
# SPEC §10.3's other reading: exact commands, an uncertain command sensor in the model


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
        if saved.get("setting") == json.loads(json.dumps(setting, default=_json_default)):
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
            partial.write_text(json.dumps(blob, default=_json_default))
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
        paths = _write(report, "sigma_cmd", out_dir, _sigma_cmd_rows(report), _plot_sigma_cmd)
        partial.unlink(missing_ok=True)
        text += "\n  wrote " + ", ".join(str(p) for p in paths)
    return report, text


def _sigma_cmd_point(sigma: float, setting: dict, progress: bool) -> dict[str, Any]:
    """One model σ_cmd of `sigma_cmd_sweep`: Fig. 20's series and Fig. 22's MIMU point."""
    t0 = time.perf_counter()
    seed, pfa, pfas = setting["seed"], setting["node_pfa"], tuple(setting["fig20_node_pfas"])
    params = _cmd_params(SpacecraftParams(accel_sd=BIAS_UNIT), setting["sigma_cmd_sim"], sigma)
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
            sampler(model, _sim_params(params), F.no_fault(setting["fig20_trials_per_point"])),
            setting["fig20_trials_per_point"],
            seed=_point_seed(seed, len(pfas)),
            chunk_size=FIG20_CHUNK,
            candidates=["gps"],
            pfa=pfa,
            progress=progress,
        )
        k, n = t.false_alarms, t.nominal
    p, lo, hi = wilson(k, n)
    n_iso = setting["isolation_trials"][0]
    model = accel_study_model(params, gps_to_accel=True)
    sim = _sim_params(params)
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


# ---------------------------------------------------------------------------------
# Fig. 21: temperature-sensor degradation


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
    chunks = _chunks(model, sample, trials, seed=seed, chunk=FIG21_CHUNK, pfa=pfa, mode=mode)
    for diag, faulty in chunks:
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
            no_t, _sampler64(no_t, base, faults), trials, _point_seed(seed, 0), pfa, name, mode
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
                    model, sample, trials, _point_seed(seed, i), pfa, name, mode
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
        paths = _write(report, "fig21", out_dir, _fig21_rows(report), _plot_fig21)
        text += "\n  wrote " + ", ".join(str(p) for p in paths)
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


# ---------------------------------------------------------------------------------
# Noise-free validation (§4.4, first paragraph)


def _noise_free_params(scale: float) -> SpacecraftParams:
    b = SpacecraftParams()
    return b.replace(
        thrust_sd=b.thrust_sd * scale,
        env_force_sd=b.env_force_sd * scale,
        temp_sd=b.temp_sd * scale,
        accel_sd=b.accel_sd * scale,
        gps_sd=b.gps_sd * scale,
        cmd_sd=0.0,
    )


def _fault_cases() -> list[tuple[str, str, F.Faults, str]]:
    """(label, kind, one-trial Faults, note) for every single fault of the study."""
    cases = [("no fault", "nominal", F.no_fault(1), "all thrusters ON")]
    for n in range(1, N_THRUSTERS + 1):
        cases.append(
            (f"thruster_{n} stuck off", "stuck_off", F.thruster_stuck_off(1, n), "all commanded ON")
        )
    for n in range(1, N_THRUSTERS + 1):
        cases.append(
            (
                f"thruster_{n} stuck on",
                "stuck_on",
                F.thruster_stuck_on(1, n),
                f"thruster_{n} commanded OFF",
            )
        )
    for n in range(1, N_THRUSTERS + 1):
        f = F.thruster_stuck_on(1, n)
        hidden = F.Faults(f.stuck_off, f.stuck_on, f.sensor_bias, np.ones_like(f.commands))
        cases.append(
            (
                f"thruster_{n} stuck on, commanded ON",
                "stuck_on_hidden",
                hidden,
                "SPEC §10.8: actual state = command",
            )
        )
    for kind, unit in (("cmd", ""), ("temp", " K"), ("accel", " m/s²"), ("gps", " m")):
        idx = range(1, N_THRUSTERS + 1) if kind in ("cmd", "temp") else AXES
        for k in idx:
            b = NOISE_FREE_BIAS[kind]
            cases.append(
                (
                    f"cmd_{k} bias" if kind == "cmd" else f"{kind}_{k} bias",
                    kind,
                    F.sensor_bias(1, f"{kind}_{k}", b),
                    f"+{b:g}{unit}",
                )
            )
    b = NOISE_FREE_BIAS["gps"]
    cases.append(
        (
            "gps group bias",
            "gps_group",
            F.group_bias(1, ("gps_x", "gps_y", "gps_z"), b),
            f"+{b:g} m on x, y, z",
        )
    )
    return cases


def _why_undetected(kind: str, in_model: bool) -> str:
    if not in_model:
        return "the faulty sensor is not in this model"
    if kind == "stuck_on_hidden":
        return "commanded ON and stuck ON: the actual state equals the command, nothing differs"
    if kind == "nominal":
        return "no fault"
    return "not observable with this maneuver and model"


def noise_free(
    out_dir: str | Path | None = None,
    *,
    trials: int | None = None,
    seed: int = 0,
    quick: bool = False,
    scale: float = NOISE_FREE_SCALE,
    pfa: float = NOISE_FREE_PFA,
    mode: str = "one_pass",
) -> tuple[dict[str, Any], str]:
    """Every single fault at tiny noise: suspect sets of the Fig. 16 and Fig. 17 models.

    `mode` "global" gives the whole model's parity test: the linear-algebraic limit
    (`scs_jax.linear_suspects`, tested case by case).

    Thesis §4.4: "We first validated the code by running a fault scenario for each
    component and sensor at very high signal-to-noise ratios". Every σ of the thesis
    (thrust, environment, temperature, accelerometer, GPS) times `scale` (1e-6), exact
    commands, float64 throughout, node P(FA) `pfa` (1e-6; false alarms are
    scale-invariant, so P(FA) must be small too). Faults: each thruster stuck off (all
    commanded ON); each stuck on (it commanded OFF; SPEC §10.8), and, to show why, each
    stuck on while commanded ON; a bias on every sensor (`NOISE_FREE_BIAS`) and on the
    GPS group. `trials` trials per fault (4; quick 1): the suspect sets must not vary.

    A fault is `covered` when some suspect suspends every faulty object (a group covers
    its members); undetected faults are listed with the reason.
    """
    start = time.perf_counter()
    trials = trials or (1 if quick else 4)
    if trials < 1:
        raise ValueError(f"trials must be >= 1; got {trials}.")
    params = _noise_free_params(scale)
    cases = _fault_cases()
    batch = F.concat(*(c[2] for c in cases))
    rows = np.repeat(np.arange(len(cases)), trials)  # trial t is case rows[t]
    faults = F.Faults(
        batch.stuck_off[rows], batch.stuck_on[rows], batch.sensor_bias[rows], batch.commands[rows]
    )
    report: dict[str, Any] = {
        "study": "noise_free",
        "mode": mode,
        "scale": scale,
        "pfa": pfa,
        "trials_per_fault": trials,
        "seed": seed,
        "bias": NOISE_FREE_BIAS,
        "models": {},
    }
    with jax.enable_x64(True):
        for key, temps in (("fig16", True), ("fig17", False)):
            model = spacecraft_model(params, temperature_sensors=temps)
            sample = sampler(model, params, faults, dtype=jnp.float64)
            names, masks = candidate_masks(model, "singles")
            sus, det, faulty = [], [], []
            for diag, fy in _chunks(
                model, sample, len(rows), seed=seed, chunk=NOISE_FREE_CHUNK, pfa=pfa, mode=mode
            ):
                sus.append(np.asarray(diag.suspects))
                det.append(np.asarray(diag.detected))
                faulty.append(fy)
            sus, det, faulty = np.concatenate(sus), np.concatenate(det), np.concatenate(faulty)
            report["models"][key] = _noise_free_model(
                model, cases, rows, names, masks, sus, det, faulty
            )
    report["runtime_s"] = time.perf_counter() - start
    text = _noise_free_text(report)
    if out_dir is not None:
        paths = _write(report, "noise_free", out_dir, _noise_free_rows(report), _plot_noise_free)
        (Path(out_dir) / "noise_free.md").write_text(noise_free_markdown(report) + "\n")
        text += "\n  wrote " + ", ".join(str(p) for p in paths) + f", {out_dir}/noise_free.md"
    return report, text


def _noise_free_model(model, cases, rows, names, masks, sus, det, faulty) -> dict[str, Any]:
    covers = ~np.any(faulty[:, None, :] & ~masks[None, :, :], axis=2) & faulty.any(1)[:, None]
    out = []
    for c, (label, kind, _, note) in enumerate(cases):
        t = np.flatnonzero(rows == c)
        sets = {tuple(names[j] for j in np.flatnonzero(sus[i])) for i in t}
        first = sorted(sets)[0]
        in_model = bool(faulty[t[0]].any()) or kind == "nominal"
        detected = bool(det[t].all())
        covered = bool(np.all(np.any(sus[t] & covers[t], axis=1)))
        faulty_names = [model.object_names[j] for j in np.flatnonzero(faulty[t[0]])]
        entry = {
            "fault": label,
            "kind": kind,
            "note": note,
            "faulty": faulty_names,
            "in_model": in_model,
            "detected": detected,
            "detected_trials": int(det[t].sum()),
            "suspects": list(first),
            "consistent_across_trials": len(sets) == 1,
            "covered": covered,
        }
        if not detected:
            entry["why_undetected"] = _why_undetected(kind, in_model)
        out.append(entry)
    faults = [e for e in out if e["kind"] != "nominal"]
    return {
        "faults": out,
        "n_faults": len(faults),
        "n_detected": sum(e["detected"] for e in faults),
        "all_detected_covered": all(e["covered"] for e in faults if e["detected"]),
        "undetected": [e["fault"] for e in faults if not e["detected"]],
        "nominal_detected": any(e["detected"] for e in out if e["kind"] == "nominal"),
    }


def _compress(names: Sequence[str]) -> list[str]:
    """["thruster_4", …, "thruster_11"] -> ["thruster_4–11"]: runs of ≥ 3 numbered names."""
    out: list[str] = []
    run: list[tuple[str, int]] = []

    def flush():
        if len(run) >= 3:
            out.append(f"{run[0][0]}_{run[0][1]}–{run[-1][1]}")
        else:
            out.extend(f"{p}_{k}" for p, k in run)
        run.clear()

    for n in names:
        prefix, _, num = n.rpartition("_")
        if num.isdigit() and run and run[-1][0] == prefix and run[-1][1] + 1 == int(num):
            run.append((prefix, int(num)))
            continue
        flush()
        if num.isdigit():
            run.append((prefix, int(num)))
        else:
            out.append(n)
    flush()
    return out


def _fmt_set(e: dict) -> str:
    if not e["in_model"]:
        return "(sensor not in model)"
    if not e["detected"]:
        return "not detected"
    s = ", ".join(_compress(e["suspects"])) or "(none)"
    return s if e["covered"] else s + " **(faulty object missing)**"


def noise_free_markdown(report: dict[str, Any]) -> str:
    """The noise-free suspect sets as a markdown table (Fig. 16 model beside Fig. 17's)."""
    a, b = report["models"]["fig16"]["faults"], report["models"]["fig17"]["faults"]
    lines = [
        "| fault | injected | suspects, Fig. 16 model | suspects, Fig. 17 model (no temperature"
        " sensors) |",
        "|---|---|---|---|",
    ]
    for x, y in zip(a, b, strict=True):
        lines.append(f"| {x['fault']} | {x['note']} | {_fmt_set(x)} | {_fmt_set(y)} |")
    return "\n".join(lines)


def _noise_free_text(r: dict) -> str:
    lines = [
        f"Noise-free validation (thesis §4.4): every σ × {r['scale']:g}, exact commands, node "
        f"P(FA) {r['pfa']:g}, float64, {r['trials_per_fault']} trial(s) per fault",
        noise_free_markdown(r),
    ]
    for key, m in r["models"].items():
        lines.append(
            f"{key}: {m['n_detected']}/{m['n_faults']} faults detected; every detected fault's "
            f"object among the suspects: {m['all_detected_covered']}; nominal trial detected: "
            f"{m['nominal_detected']}"
        )
        for e in m["faults"]:
            if e["kind"] != "nominal" and not e["detected"]:
                lines.append(f"  undetected: {e['fault']}: {e['why_undetected']}")
            if not e["consistent_across_trials"]:
                lines.append(f"  suspect set varies across trials: {e['fault']}")
    lines.append(f"runtime {r['runtime_s']:.1f} s")
    return "\n".join(lines)


def _noise_free_rows(r: dict) -> list[dict]:
    return [
        {
            "model": key,
            "fault": e["fault"],
            "kind": e["kind"],
            "note": e["note"],
            "in_model": e["in_model"],
            "detected": e["detected"],
            "covered": e["covered"],
            "n_suspects": len(e["suspects"]),
            "suspects": " ".join(e["suspects"]),
        }
        for key, m in r["models"].items()
        for e in m["faults"]
    ]


def _plot_noise_free(r: dict):
    """Suspect-set size per fault, both models."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 4.5), layout="constrained")
    ax = fig.subplots()
    for j, (key, m) in enumerate(r["models"].items()):
        sizes = [len(e["suspects"]) if e["detected"] else 0 for e in m["faults"]]
        ax.bar(np.arange(len(sizes)) + 0.4 * j, sizes, width=0.4, label=f"{key} model")
    labels = [e["fault"] for e in r["models"]["fig16"]["faults"]]
    ax.set_xticks(np.arange(len(labels)) + 0.2, labels, rotation=90, fontsize=6)
    ax.set(ylabel="suspects (0: not detected)", title="Noise-free validation: suspect-set sizes")
    ax.legend()
    return fig
