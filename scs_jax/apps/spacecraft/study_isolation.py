"""Accelerometer-fault studies of thesis §4.4.3–4.4.4 (Figs. 22–28) on the spacecraft.

    report, text = fig22("results")   # MIMU vs LN200 ROC over node P(FA)
    report, text = fig24("results")   # F/σ_env = 100 vs 10
    report, text = fig27("results")   # redundant accelerometers, SCS vs tuned FT

Each study returns its JSON report (also written to `out_dir/figNN.json`, with a CSV
and, when matplotlib is installed, a PNG) and the printed text, ours beside the
thesis's. Every point is `trials` nominal + `trials` faulty trials (thesis: 1000 +
1000), run by `montecarlo.run`, with the Wilson intervals of `montecarlo.metrics`.
Isolation is scored over detected faulty trials and over all faulty trials (SPEC
§10.9): "correct" means the biased accelerometer is among the suspects.

The fault is a step bias on the x accelerometer. §4.4.3: "The bias was equal to 9 times
the nominal accelerometer noise standard deviation given in Table 2", so 9 × 0.00212
m/s² for both IMUs (2.75 σ of the LN200). Figs. 24–25's F/σ_env is the thrust of one
thruster (216 N) over the environmental force σ: σ_env = 2.16 N and 21.6 N. §4.4.4's
bias is `ratio × 0.00212` on the MIMU x channel of the redundant model.

P(FA) and P(MD) on the plots are the empirical, system-level rates (a trial is a false
alarm when any node rejects), the thesis's axes; the node P(FA) given to every node is
the sweep variable.

Thesis ambiguities that change a result, each a parameter, both sides reported:

- `gps_to_accel`: the model as built (Fig. 16, Eqs. 4.25–4.26) sends the GPS position
  back through the integrator, so each acceleration node holds a fourth value
  `2(r − r0 − v0 dt)/dt²` of σ 2.4 m/s². §4.4.4 says its redundant model had "3
  measurements at the accelerometer nodes, originating from the 2 sensors and a
  forward propagated value": no such value. False builds that model (integrators
  without Eq. 4.25). It matters little to SCS (the value has weight ≈ 0; it costs a
  dof) and decides FT, whose max − min ignores variances. Default: True for Figs.
  22–25 (nothing stated there), False for Fig. 27 (stated).
- `model_env` (Fig. 24): "matched" gives the constraint model the simulated σ_env (the
  dynamics' Q follows the disturbance); "table2" keeps Table 2's 1 N in the model
  while the simulation varies it (§4.4.3 only says it was "simulated" with a varying σ).
- Fig. 26's tuned nodes (`ft_nodes`): "ax" tunes the x acceleration node only (every
  other node is unaffected by the fault, or is "affected but set high"); "accel" also
  tunes ay and az, each for the same bias on its own MIMU channel.
- SCS's node P(FA) of 0.007 (`scs_pfa`): a variant uses instead the node P(FA) at which
  our system P(FA) equals what 0.007 gave the thesis (Fig. 20: 2.9 × 0.007 + 0.00015).
- The command read-back σ (SPEC §10.3), `sigma_cmd_sim` (the simulator's `cmd_sd`) and
  `sigma_cmd_model` (the σ the model assumes, `cmd_model_sd`); both 0 by default, the
  thesis's "commands are known perfectly". `study_detection.sigma_cmd_sweep` shows what
  a model σ with exact simulated commands does.
"""

from __future__ import annotations

import csv
import json
import math
import time
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ...consistency import FixedThreshold
from ...engine import detect, diagnose
from ...model import CompiledModel
from ...montecarlo import metrics, run, trial_keys
from ...single_node import optimal_ft_threshold
from ...stats import chi2_sf, expected_pmd, noncentrality
from . import faults as F
from .model import spacecraft_model
from .params import AXES, LN200_ACCEL_SD, SpacecraftParams, force_directions, sensor_names
from .scenarios import sampler

__all__ = [
    "BIAS_UNIT",
    "DEFAULT_PFAS",
    "THESIS_FIG22",
    "THESIS_FIG24",
    "THESIS_FIG27",
    "accel_node_sigmas",
    "accel_study_model",
    "fig22",
    "fig24",
    "fig27",
    "pfa_for_system_rate",
    "tune_ft",
]

BIAS_UNIT = 0.00212
"""m/s²: Table 2's accelerometer σ (MIMU); §4.4.3's bias is 9 × this, §4.4.4's ratio × this."""
DEFAULT_PFAS = tuple(float(p) for p in np.logspace(-6, -1, 21))
"""Node P(FA) of the ROC sweeps: 1e-6 … 0.1, four per decade (the low end traces the
LN200 and F/σ_env = 10 curves up towards the top of Figs. 22 and 24)."""
QUICK_PFAS = (1e-4, 1e-3, 1e-2, 1e-1)
DEFAULT_TRIALS, QUICK_TRIALS = 1000, 100
MAX_CHUNK = 2000  # trials per diagnose call (nominal and faulty interleaved)
PLOTTED_PFA = 0.1  # Figs. 22 and 24 plot system P(FA) from 0 to 0.1
FIG22_BIAS = 9 * BIAS_UNIT
ENV_RATIOS = (100.0, 10.0)  # F / σ_env of Figs. 24–25
FIG27_RATIOS = (5.0, 6.0, 7.0, 8.0, 9.0, 10.0)
FIG27_QUICK_RATIOS = (5.0, 8.0, 10.0)
HIGH = math.inf  # FT threshold of a node "set high": it never rejects

THESIS_FIG22 = {
    "source": "§4.4.3, Figs. 22–23",
    "mimu": {
        "correct_isolation": [0.956, 0.995],
        "claim": "P(MD) < 1 % and P(FA) < 3 % (some input P(FA))",
        "claim_pmd": 0.01,
        "claim_pfa": 0.03,
    },
    "ln200": {"correct_isolation": [0.845, 0.980]},
    "mean_suspects": 8,
    "trials_per_point": [1000, 1000],
}
THESIS_FIG24 = {
    "source": "§4.4.3, Figs. 24–25",
    "f_env_100": {
        "correct_isolation": [0.933, 0.994],
        "claim": "P(MD) < 2 % and P(FA) < 5 % (some input P(FA))",
        "claim_pmd": 0.02,
        "claim_pfa": 0.05,
    },
    "f_env_10": {"note": "no numbers in the text; the curve lies far from the origin"},
    "mean_suspects": 8,
    "trials_per_point": [1000, 1000],
}
THESIS_FIG27 = {
    "source": "§4.4.4, Figs. 26–28",
    "scs": {
        "fom_acceptable_from_ratio": 8.0,
        "correct_isolation": 0.95,
        "isolation_acceptable_from_ratio": 6.0,
    },
    "ft": {"fom_acceptable_from_ratio": None, "correct_isolation": 0.85},
    "acceptable_fom": 0.95,
    "scs_node_pfa": 0.007,
    "ft_tuned_at_ratio": 8.0,
    "fig20_fit": {"slope": 2.9, "intercept": 0.00015},
    "trials_per_point": [1000, 1000],
}


# ----------------------------------------------------------------------------- models


def _cmd_params(params: SpacecraftParams, sim: float, model: float) -> SpacecraftParams:
    """`params` with simulated command σ `sim` and model command σ `model` (SPEC §10.3).

    Equal σ's leave `cmd_model_sd` None, so the defaults (0, 0) give back `params`
    itself and today's compiled kernels."""
    sim, model = float(sim), float(model)
    return params.replace(cmd_sd=sim, cmd_model_sd=None if model == sim else model)


def _sim_params(params: SpacecraftParams) -> SpacecraftParams:
    """`params` as the simulator needs them: `cmd_model_sd` (the model's alone) dropped,
    so every model σ_cmd shares one pytree structure and the simulator's kernels."""
    return params.replace(cmd_model_sd=None)


def accel_study_model(
    params: SpacecraftParams | None = None, *, gps_to_accel: bool = True
) -> CompiledModel:
    """The Fig. 16 model of `params`; `gps_to_accel=False`: its integrators without the
    reverse Eq. 4.25 (see the module docstring). Same structure, same compiled kernels,
    whatever the σ's."""
    return spacecraft_model(params, gps_to_accel=gps_to_accel)


def accel_node_sigmas(
    params: SpacecraftParams, axis: int = 0, *, gps_to_accel: bool = True
) -> np.ndarray:
    """σ (m/s²) of the values at acceleration node `axis` with every thruster ON.

    Order: accelerometer, second accelerometer (`redundant_accel`), dynamics forward
    value √(Σ σ_F,i² + σ_env²) / m (Eqs. 4.19–4.21; σ_F,i² = (σ_cmd Fnom d)² + (Fstd d)²),
    GPS reverse 2 σ_gps / dt² (Eq. 4.26, when `gps_to_accel`).
    """
    d = np.asarray(force_directions(params))[:, axis]
    d = d[np.abs(d) > 1e-12]
    cmd = params.model_cmd_sd  # the model's belief: the forces come from the command reading
    f_var = np.sum((cmd * params.thrust_nominal * d) ** 2 + (params.thrust_sd * d) ** 2)
    out = [params.accel_sd]
    if params.redundant_accel:
        out.append(params.accel2_sd)
    out.append(math.sqrt(f_var + params.env_force_sd**2) / params.mass)
    if gps_to_accel:
        out.append(2 * params.gps_sd / params.dt_vhm**2)
    return np.array(out)


def _expected(params: SpacecraftParams, bias: float, pfa: float, gps_to_accel: bool) -> dict:
    """λ, dof and the chi-square test's P(MD) at the faulty node alone (Eqs. 3.2–3.3)."""
    sig = accel_node_sigmas(params, gps_to_accel=gps_to_accel)
    lam = float(noncentrality(sig, 0, bias))
    dof = len(sig) - 1
    return {"lambda": lam, "dof": dof, "node_pmd": float(expected_pmd(pfa, dof, lam))}


# ----------------------------------------------------------------------------- trials


def _interleave(a: F.Faults, b: F.Faults) -> F.Faults:
    """Trials a0, b0, a1, b1, …: every prefix of the run (a chunk, the diagnostics'
    first chunk) holds nominal and faulty trials in equal numbers."""
    both = F.concat(a, b)
    n = a.n_trials
    idx = np.ravel(np.column_stack([np.arange(n), n + np.arange(n)]))
    return F.Faults(
        both.stuck_off[idx],
        both.stuck_on[idx],
        both.sensor_bias[idx],
        both.commands[idx],
        sensor_names=both.sensor_names,
    )


def _fault_batch(params: SpacecraftParams, trials: int, sensor: str, bias: float) -> F.Faults:
    names = sensor_names(params)
    return _interleave(
        F.no_fault(trials, sensors=names), F.sensor_bias(trials, sensor, bias, sensors=names)
    )


def _chunk(trials: int) -> int:
    return min(2 * trials, MAX_CHUNK)


def _score(model, sample, trials: int, seed: int, **diagnose_kwargs) -> dict:
    tally = run(model, sample, 2 * trials, seed=seed, chunk_size=_chunk(trials), **diagnose_kwargs)
    return metrics(tally)


def _chunks(sample, trials: int, seed: int):
    """`run`'s chunks of the 2·trials trials (same keys; the last padded by repeating its
    last trial, so every chunk has one shape): (readings, faulty [size], n counted)."""
    total, size = 2 * trials, _chunk(trials)
    keys = trial_keys(seed, total)
    for start in range(0, total, size):
        n = min(size, total - start)
        idx = np.minimum(np.arange(start, start + size), start + n - 1)
        t = sample(keys[idx], idx)
        yield np.asarray(t.readings), np.asarray(t.faulty).any(axis=1), n


def _node_statistics(model, sample, trials: int, seed: int, **detect_kwargs):
    """Unsuspended node statistics of all 2·trials trials: (statistic, dof [n, n_nodes],
    faulty [n])."""
    stat, dof, faulty = [], [], []
    for readings, f, n in _chunks(sample, trials, seed):
        nodes = detect(model, readings, **detect_kwargs)
        stat.append(np.asarray(nodes.statistic)[:n])
        dof.append(np.asarray(nodes.dof)[:n])
        faulty.append(f[:n])
    return np.concatenate(stat), np.concatenate(dof), np.concatenate(faulty)


def _rates(reject: np.ndarray, names: Sequence[str], floor: float = 0.0) -> dict[str, float]:
    rate = reject.mean(axis=0) if reject.size else np.zeros(len(names))
    keep = [(n, float(r)) for n, r in zip(names, rate, strict=True) if r > floor]
    return dict(sorted(keep, key=lambda kv: -kv[1]))


def _diagnostics(
    model: CompiledModel, sample, trials: int, seed: int, sensor: str, **diagnose_kwargs
) -> dict:
    """Why detection and isolation come out as they do, on `run`'s first chunk (all
    trials up to 1000 + 1000).

    nominal_node_fa: per-node false-alarm rate in nominal trials.
    faulty_node_reject: per-node rejection rate in faulty trials (≥ 1 %).
    suspects: share of detected faulty trials naming each suspect; top_sets: the most
        common suspect sets.
    without_sensor: the faulty trials diagnosed with `sensor`'s reading removed (the
        same as suspending it): the share in which some node still rejects, and which
        nodes. A detected faulty trial isolates correctly iff none does.
    """
    readings, faulty, n = next(_chunks(sample, trials, seed))
    readings, faulty = readings[:n], faulty[:n]
    diag = diagnose(model, readings, **diagnose_kwargs)
    det = np.asarray(diag.detected)
    rej = np.asarray(diag.nodes.reject)
    df = np.flatnonzero(det & faulty)
    names = Counter(n for t in df for n in diag.suspect_names(int(t)))
    sets = Counter(tuple(diag.suspect_names(int(t))) for t in df)
    cut = readings.copy()
    cut[:, model.sensor_names.index(sensor)] = np.nan
    still = np.asarray(detect(model, cut, **diagnose_kwargs).reject)[faulty]
    return {
        "trials": {"nominal": int((~faulty).sum()), "faulty": int(faulty.sum())},
        "nominal_node_fa": _rates(rej[~faulty], model.node_names),
        "faulty_node_reject": _rates(rej[faulty], model.node_names, 0.01),
        "suspects": {k: v / max(len(df), 1) for k, v in names.most_common()},
        "top_sets": [
            {"set": list(s), "share": c / max(len(df), 1)} for s, c in sets.most_common(3)
        ],
        "without_sensor": {
            "sensor": sensor,
            "some_node_rejects": float(still.any(axis=1).mean()) if still.size else math.nan,
            "node_reject": _rates(still, model.node_names),
        },
    }


# ----------------------------------------------------------------------------- ROC studies


def _roc_series(
    model,
    sim_params,
    bias,
    pfas,
    trials,
    seed,
    *,
    expected_params,
    gps_to_accel,
    sensor="accel_x",
    mode="one_pass",
) -> list[dict]:
    sample = sampler(model, sim_params, _fault_batch(sim_params, trials, sensor, bias))
    out = []
    for p in pfas:
        m = _score(model, sample, trials, seed, pfa=p, mode=mode)
        out.append(
            {"node_pfa": p, **m, "expected": _expected(expected_params, bias, p, gps_to_accel)}
        )
    return out


def _range(points: Sequence[dict], key: str) -> list[float]:
    vals = [p[key][0] if isinstance(p[key], list) else p[key] for p in points]
    vals = [v for v in vals if not math.isnan(v)]
    return [min(vals), max(vals)] if vals else [math.nan, math.nan]


def _roc_summary(points: list[dict], claim: dict | None = None) -> dict:
    """Ranges over the points inside the thesis's plotted P(FA) range (≤ 0.1) and all."""
    shown = [p for p in points if p["pfa"][0] <= PLOTTED_PFA] or points
    best = max(points, key=lambda p: p["fom"][0])
    out = {
        "points_in_plotted_range": len(shown),
        "pfa": _range(shown, "pfa"),
        "pmd": _range(shown, "pmd"),
        "correct_isolation_detected": _range(shown, "correct_isolation_detected"),
        "correct_isolation_all": _range(shown, "correct_isolation_all"),
        "mean_suspects": _range(shown, "mean_suspects"),
        "all_points": {
            k: _range(points, k)
            for k in (
                "pfa",
                "pmd",
                "correct_isolation_detected",
                "correct_isolation_all",
                "mean_suspects",
            )
        },
        "best_fom": {
            "node_pfa": best["node_pfa"],
            "pfa": best["pfa"][0],
            "pmd": best["pmd"][0],
            "fom": best["fom"][0],
        },
        "lambda_ax": points[0]["expected"]["lambda"],
        "dof_ax": points[0]["expected"]["dof"],
    }
    if claim is not None:
        ok = [p for p in points if p["pfa"][0] < claim["claim_pfa"]]
        out["claim"] = {
            "text": claim["claim"],
            "min_pmd_at_pfa_below": min((p["pmd"][0] for p in ok), default=math.nan),
            "met": any(p["pmd"][0] < claim["claim_pmd"] for p in ok),
        }
    return out


def _roc_table(title: str, points: list[dict]) -> list[str]:
    lines = [
        f"  {title}",
        "    node P(FA) | P(FA)   P(MD)   FOM   | correct/det  correct/all | suspects"
        " | expected node P(MD)",
    ]
    for p in points:
        lines.append(
            f"    {p['node_pfa']:10.2e} | {p['pfa'][0]:.4f}  {p['pmd'][0]:.4f}  {p['fom'][0]:.3f}"
            f" |    {p['correct_isolation_detected'][0]:6.1%}       "
            f"{p['correct_isolation_all'][0]:6.1%} |   {p['mean_suspects']:5.2f}"
            f"  | {p['expected']['node_pmd']:.4f}"
        )
    return lines


def _summary_line(name: str, s: dict, thesis: dict) -> str:
    ci = s["correct_isolation_detected"]
    ca = s["correct_isolation_all"]
    line = (
        f"  {name}: λ_ax {s['lambda_ax']:.1f} (dof {s['dof_ax']}); correct isolation, "
        f"P(FA) ≤ {PLOTTED_PFA}: {ci[0]:.1%}–{ci[1]:.1%} of detected, {ca[0]:.1%}–"
        f"{ca[1]:.1%} of all faulty"
    )
    if "correct_isolation" in thesis:
        t = thesis["correct_isolation"]
        line += f" (thesis {t[0]:.1%}–{t[1]:.1%})"
    ms = s["mean_suspects"]
    line += f"; mean suspects {ms[0]:.2f}–{ms[1]:.2f} (thesis ≈ 8)"
    if "claim" in s:
        c = s["claim"]
        line += (
            f"; {c['text']}: {'met' if c['met'] else 'NOT met'} (min P(MD) at those "
            f"P(FA): {c['min_pmd_at_pfa_below']:.4f})"
        )
    return line


def _diag_lines(name: str, d: dict) -> list[str]:
    fa = ", ".join(f"{k} {v:.3f}" for k, v in list(d["nominal_node_fa"].items())[:6])
    sus = ", ".join(f"{k} {v:.0%}" for k, v in list(d["suspects"].items())[:9])
    ws = d["without_sensor"]
    still = ", ".join(f"{k} {v:.3f}" for k, v in list(ws["node_reject"].items())[:6])
    return [
        f"  {name} diagnostics ({d['trials']['nominal']} + {d['trials']['faulty']} trials):",
        f"    nominal false alarms by node (top): {fa}",
        f"    suspects (share of detected faulty trials): {sus}",
        f"    with {ws['sensor']} removed, some node still rejects in "
        f"{ws['some_node_rejects']:.1%} of faulty trials: {still}",
    ]


def _variant_runs(quick: bool, variants: bool | None) -> bool:
    return (not quick) if variants is None else variants


def fig22(
    out_dir: str | Path | None = None,
    *,
    trials: int | None = None,
    seed: int = 0,
    quick: bool = False,
    pfas: Sequence[float] | None = None,
    gps_to_accel: bool = True,
    variants: bool | None = None,
    diagnostic_pfa: float = 1e-3,
    mode: str = "one_pass",
    sigma_cmd_model: float = 0.0,
    sigma_cmd_sim: float = 0.0,
) -> tuple[dict, str]:
    """Figs. 22–23: x-accelerometer bias 9 × 0.00212 m/s², MIMU vs LN200 accelerometers.

    `sigma_cmd_model`, `sigma_cmd_sim`: the command read-back σ the model assumes and
    the simulator draws (SPEC §10.3; 0 and 0, exact commands, by default).

    `mode` "global": the whole model's parity test; the ROC's P(FA) axis is then that
    one test's P(FA), and the per-node diagnostics are left out.

    ROC over the node P(FA) `pfas` (default `DEFAULT_PFAS`; quick: `QUICK_PFAS` and 100
    + 100 trials). Both IMUs use the same trial keys. `variants` (default: not quick)
    adds the other `gps_to_accel` reading. Returns (report, text).
    """
    start = time.perf_counter()
    trials = trials or (QUICK_TRIALS if quick else DEFAULT_TRIALS)
    pfas = tuple(pfas or (QUICK_PFAS if quick else DEFAULT_PFAS))

    def study(g: bool) -> dict:
        res: dict[str, Any] = {"points": []}
        for imu, sd in (("mimu", BIAS_UNIT), ("ln200", LN200_ACCEL_SD)):
            params = _cmd_params(SpacecraftParams(accel_sd=sd), sigma_cmd_sim, sigma_cmd_model)
            model = accel_study_model(params, gps_to_accel=g)
            pts = _roc_series(
                model,
                params,
                FIG22_BIAS,
                pfas,
                trials,
                seed,
                expected_params=params,
                gps_to_accel=g,
                mode=mode,
            )
            res["points"] += [{"imu": imu, "accel_sd": sd, **p} for p in pts]
            claim = THESIS_FIG22[imu] if "claim" in THESIS_FIG22[imu] else None
            res[imu] = {"accel_sd": sd, "bias_over_sd": FIG22_BIAS / sd, **_roc_summary(pts, claim)}
            res.setdefault("diagnostics", {})
            if mode != "one_pass":
                continue
            sample = sampler(model, params, _fault_batch(params, trials, "accel_x", FIG22_BIAS))
            res["diagnostics"][imu] = {
                "node_pfa": diagnostic_pfa,
                **_diagnostics(model, sample, trials, seed, "accel_x", pfa=diagnostic_pfa),
            }
        return res

    main = study(gps_to_accel)
    report: dict[str, Any] = {
        "thesis": THESIS_FIG22,
        "mimu": main["mimu"],
        "ln200": main["ln200"],
        "points": main["points"],
        "setting": {
            "bias": FIG22_BIAS,
            "fault": "accel_x",
            "trials": [trials, trials],
            "seed": seed,
            "node_pfas": list(pfas),
            "gps_to_accel": gps_to_accel,
            "dtype": "float32",
            "mode": mode,
            "sigma_cmd_model": float(sigma_cmd_model),
            "sigma_cmd_sim": float(sigma_cmd_sim),
        },
        "diagnostics": main["diagnostics"],
        "variants": {},
    }
    if _variant_runs(quick, variants):
        report["variants"][f"gps_to_accel={not gps_to_accel}"] = study(not gps_to_accel)
    report["runtime_s"] = time.perf_counter() - start
    text = _fig22_text(report)
    return report, _write(report, "fig22", out_dir, text, _plot_roc, _roc_csv)


def _fig22_text(r: dict) -> str:
    s = r["setting"]
    lines = [
        f"Fig. 22–23 (thesis §4.4.3): accel_x bias {s['bias']:.5f} m/s² (9 × 0.00212), "
        f"{s['trials'][0]} nominal + {s['trials'][1]} faulty trials per point, seed {s['seed']}, "
        f"gps_to_accel={s['gps_to_accel']}, command σ model {s['sigma_cmd_model']:g} / "
        f"simulated {s['sigma_cmd_sim']:g}",
    ]
    for imu in ("mimu", "ln200"):
        pts = [p for p in r["points"] if p["imu"] == imu]
        lines += _roc_table(
            f"{imu.upper()} (σ {pts[0]['accel_sd']:.5f} m/s², bias {r[imu]['bias_over_sd']:.2f} σ)",
            pts,
        )
    for imu in ("mimu", "ln200"):
        lines.append(_summary_line(imu.upper(), r[imu], r["thesis"][imu]))
    for imu in r["diagnostics"]:
        lines += _diag_lines(
            f"{imu.upper()} at node P(FA) {r['diagnostics'][imu]['node_pfa']}",
            r["diagnostics"][imu],
        )
    for name, v in r["variants"].items():
        lines.append(f"  variant {name}:")
        for imu in ("mimu", "ln200"):
            lines.append("  " + _summary_line(imu.upper(), v[imu], r["thesis"][imu]))
    lines.append(f"  ({r['runtime_s']:.1f} s)")
    return "\n".join(lines)


def fig24(
    out_dir: str | Path | None = None,
    *,
    trials: int | None = None,
    seed: int = 0,
    quick: bool = False,
    pfas: Sequence[float] | None = None,
    model_env: str = "matched",
    gps_to_accel: bool = True,
    variants: bool | None = None,
    diagnostic_pfa: float = 1e-3,
) -> tuple[dict, str]:
    """Figs. 24–25: the Fig. 22 fault (MIMU) with F/σ_env = 100 and 10 (σ_env 2.16, 21.6 N).

    `model_env`: "matched" (the model's dynamics Q uses the simulated σ_env) or
    "table2" (the model keeps 1 N). `variants` (default: not quick) adds the other
    `model_env`. Returns (report, text).
    """
    if model_env not in ("matched", "table2"):
        raise ValueError(f"model_env must be 'matched' or 'table2'; got {model_env!r}.")
    start = time.perf_counter()
    trials = trials or (QUICK_TRIALS if quick else DEFAULT_TRIALS)
    pfas = tuple(pfas or (QUICK_PFAS if quick else DEFAULT_PFAS))
    base = SpacecraftParams()

    def study(env_mode: str) -> dict:
        res: dict[str, Any] = {"points": []}
        for ratio in ENV_RATIOS:
            key = f"f_env_{ratio:g}"
            sim = base.replace(env_force_sd=base.thrust_nominal / ratio)
            believed = sim if env_mode == "matched" else base
            model = accel_study_model(believed, gps_to_accel=gps_to_accel)
            pts = _roc_series(
                model,
                sim,
                FIG22_BIAS,
                pfas,
                trials,
                seed,
                expected_params=believed,
                gps_to_accel=gps_to_accel,
            )
            res["points"] += [
                {
                    "f_over_env": ratio,
                    "env_force_sd": sim.env_force_sd,
                    "model_env_force_sd": believed.env_force_sd,
                    **p,
                }
                for p in pts
            ]
            thesis = THESIS_FIG24[key]
            res[key] = {
                "env_force_sd": sim.env_force_sd,
                "model_env_force_sd": believed.env_force_sd,
                **_roc_summary(pts, thesis if "claim" in thesis else None),
            }
            sample = sampler(model, sim, _fault_batch(sim, trials, "accel_x", FIG22_BIAS))
            res.setdefault("diagnostics", {})[key] = {
                "node_pfa": diagnostic_pfa,
                **_diagnostics(model, sample, trials, seed, "accel_x", pfa=diagnostic_pfa),
            }
        return res

    main = study(model_env)
    report: dict[str, Any] = {
        "thesis": THESIS_FIG24,
        "f_env_100": main["f_env_100"],
        "f_env_10": main["f_env_10"],
        "points": main["points"],
        "setting": {
            "bias": FIG22_BIAS,
            "fault": "accel_x",
            "accel_sd": base.accel_sd,
            "thrust": base.thrust_nominal,
            "trials": [trials, trials],
            "seed": seed,
            "node_pfas": list(pfas),
            "model_env": model_env,
            "gps_to_accel": gps_to_accel,
            "dtype": "float32",
        },
        "diagnostics": main["diagnostics"],
        "variants": {},
    }
    if _variant_runs(quick, variants):
        other = "table2" if model_env == "matched" else "matched"
        report["variants"][f"model_env={other}"] = study(other)
    report["runtime_s"] = time.perf_counter() - start
    text = _fig24_text(report)
    return report, _write(report, "fig24", out_dir, text, _plot_roc, _roc_csv)


def _fig24_text(r: dict) -> str:
    s = r["setting"]
    lines = [
        f"Fig. 24–25 (thesis §4.4.3): accel_x bias {s['bias']:.5f} m/s² (MIMU), F = "
        f"{s['thrust']:g} N, {s['trials'][0]} + {s['trials'][1]} trials per point, seed "
        f"{s['seed']}, model_env={s['model_env']}, gps_to_accel={s['gps_to_accel']}",
    ]
    for ratio in ENV_RATIOS:
        key = f"f_env_{ratio:g}"
        pts = [p for p in r["points"] if p["f_over_env"] == ratio]
        lines += _roc_table(
            f"F/σ_env = {ratio:g} (σ_env {r[key]['env_force_sd']:g} N; model "
            f"{r[key]['model_env_force_sd']:g} N)",
            pts,
        )
    for ratio in ENV_RATIOS:
        key = f"f_env_{ratio:g}"
        lines.append(_summary_line(f"F/σ_env {ratio:g}", r[key], r["thesis"][key]))
    for ratio in ENV_RATIOS:
        key = f"f_env_{ratio:g}"
        d = r["diagnostics"][key]
        lines += _diag_lines(f"F/σ_env {ratio:g} at node P(FA) {d['node_pfa']}", d)
    for name, v in r["variants"].items():
        lines.append(f"  variant {name}:")
        for ratio in ENV_RATIOS:
            key = f"f_env_{ratio:g}"
            lines.append("  " + _summary_line(f"F/σ_env {ratio:g}", v[key], r["thesis"][key]))
    lines.append(f"  ({r['runtime_s']:.1f} s)")
    return "\n".join(lines)


# ----------------------------------------------------------------------------- Fig. 27


def tune_ft(
    model: CompiledModel,
    params: SpacecraftParams,
    nodes: Sequence[str],
    bias: float,
    trials: int,
    seed: int,
) -> dict[str, dict[str, float]]:
    """FT thresholds of §4.4.4: each node of `nodes` tuned for best FOM, the rest high.

    Node `a<k>` is tuned for a `bias` on its own MIMU channel `accel_<k>`, on `trials`
    nominal + `trials` faulty tuning trials (keys of `seed`): the threshold with the
    best empirical FOM (Eq. 3.6) of that node's max − min statistic, found exactly
    (`single_node.optimal_ft_threshold`). With the other nodes set high, the x node's
    FOM is the system FOM of an x fault. Returns {node: {"threshold", "fom"}} (m/s²).
    """
    high = FixedThreshold(jnp.full((model.n_nodes,), HIGH))
    out = {}
    for node in nodes:
        axis = node[1:]
        if node[:1] != "a" or axis not in AXES:
            raise ValueError(f"FT tuning covers acceleration nodes ax, ay, az; got {node!r}.")
        sample = sampler(model, params, _fault_batch(params, trials, f"accel_{axis}", bias))
        stat, _, faulty = _node_statistics(model, sample, trials, seed, test=high)
        col = stat[:, model.node_index(node)]
        t, f = optimal_ft_threshold(jnp.asarray(col[~faulty]), jnp.asarray(col[faulty]))
        out[node] = {"threshold": float(t), "fom": float(f)}
    return out


def pfa_for_system_rate(statistic: np.ndarray, dof: np.ndarray, target: float) -> float:
    """The node P(FA), the same at every node, at which a share `target` of nominal
    trials raises an alarm, from their chi-square statistics D and dof [n, n_nodes].

    A node rejects iff its p-value χ²sf(D | dof) < P(FA) (dof ≥ 1), so the system
    false-alarm rate at P(FA) p is the share of trials whose smallest p-value is below
    p: p is the `target` quantile of the smallest p-values.
    """
    dof = np.asarray(dof)
    sf = np.asarray(chi2_sf(np.asarray(statistic, float), np.maximum(dof, 1).astype(float)))
    pval = np.where(dof >= 1, sf, 1.0)
    return float(np.quantile(pval.min(axis=1), target))


def _ratio_series(model, params, ratios, trials, seeds, **diagnose_kwargs) -> dict[str, list]:
    out: dict[str, list] = {name: [] for name in seeds}
    for ratio in ratios:
        sample = sampler(model, params, _fault_batch(params, trials, "accel_x", ratio * BIAS_UNIT))
        for name, s in seeds.items():
            out[name].append(
                {
                    "ratio": ratio,
                    "bias": ratio * BIAS_UNIT,
                    **_score(model, sample, trials, s, **diagnose_kwargs),
                }
            )
    return out


def _fig27_study(
    params,
    ratios,
    trials,
    seed,
    *,
    gps_to_accel,
    ft_nodes,
    scs_pfa,
    tune_ratio,
    methods=("scs", "ft"),
) -> dict:
    """SCS and/or FT (`methods`) over `ratios`, scored on fresh and tuning trials."""
    model = accel_study_model(params, gps_to_accel=gps_to_accel)
    seeds = {"fresh": seed + 1, "tuning": seed}
    sample = sampler(model, params, _fault_batch(params, trials, "accel_x", tune_ratio * BIAS_UNIT))
    out: dict[str, Any] = {"diagnostics": {"ratio": tune_ratio}}
    if "scs" in methods:
        scs = _ratio_series(model, params, ratios, trials, seeds, pfa=scs_pfa)
        for series in scs.values():
            for p in series:
                p["expected"] = _expected(params, p["bias"], scs_pfa, gps_to_accel)
        out["scs"] = {"node_pfa": scs_pfa, **scs}
        out["diagnostics"]["scs"] = _diagnostics(
            model, sample, trials, seeds["fresh"], "accel_x", pfa=scs_pfa
        )
    if "ft" in methods:
        nodes = ("ax",) if ft_nodes == "ax" else ("ax", "ay", "az")
        tuned = tune_ft(model, params, nodes, tune_ratio * BIAS_UNIT, trials, seed)
        thr = np.full(model.n_nodes, HIGH)
        for node, v in tuned.items():
            thr[model.node_index(node)] = v["threshold"]
        test = FixedThreshold(jnp.asarray(thr))
        fts = _ratio_series(model, params, ratios, trials, seeds, test=test)
        out["ft"] = {"thresholds": tuned, "others": "inf (never reject)", **fts}
        out["diagnostics"]["ft"] = _diagnostics(
            model, sample, trials, seeds["fresh"], "accel_x", test=test
        )
    out["summary"] = _fig27_summary({m: out[m] for m in methods})
    return out


def _fig27_summary(results: dict) -> dict:
    """Per method and trial set: FOM and correct-isolation ranges, and the first ratio
    reaching the thesis's acceptable 0.95."""

    def first(series, key, level=0.95):
        hit = [p["ratio"] for p in series if p[key][0] >= level]
        return min(hit) if hit else None

    out = {}
    for name, res in results.items():
        for trials in ("fresh", "tuning"):
            series = res[trials]
            out[f"{name}_{trials}"] = {
                "fom_acceptable_from_ratio": first(series, "fom"),
                "fom": _range(series, "fom"),
                "correct_isolation_detected": _range(series, "correct_isolation_detected"),
                "correct_isolation_all": _range(series, "correct_isolation_all"),
                "isolation_acceptable_from_ratio": first(series, "correct_isolation_detected"),
            }
    return out


def fig27(
    out_dir: str | Path | None = None,
    *,
    trials: int | None = None,
    seed: int = 0,
    quick: bool = False,
    ratios: Sequence[float] | None = None,
    scs_pfa: float = 0.007,
    tune_ratio: float = 8.0,
    gps_to_accel: bool = False,
    ft_nodes: str = "ax",
    variants: bool | None = None,
    sigma_cmd_model: float = 0.0,
    sigma_cmd_sim: float = 0.0,
) -> tuple[dict, str]:
    """Figs. 26–28 (§4.4.4): redundant accelerometers (MIMU + LN200 per axis), bias
    ratio × 0.00212 on the MIMU x channel, ratio 5…10; SCS at node P(FA) `scs_pfa`
    everywhere against FT tuned at `tune_ratio` (`tune_ft`).

    Both are scored on fresh trials (keys of seed + 1; SPEC §10.2) and on the tuning
    trials (keys of `seed`: the same nominal trials, the same noise draws in the faulty
    ones, the thesis's practice). `variants` (default: not quick) adds the other
    `gps_to_accel`, `ft_nodes="accel"`, and SCS at the node P(FA) that gives our model
    the system P(FA) the thesis's 0.007 gave its own (Fig. 20's fit).
    `sigma_cmd_model`, `sigma_cmd_sim`: the command read-back σ the model assumes and
    the simulator draws (SPEC §10.3; 0 and 0 by default).
    """
    if ft_nodes not in ("ax", "accel"):
        raise ValueError(f"ft_nodes must be 'ax' or 'accel'; got {ft_nodes!r}.")
    start = time.perf_counter()
    trials = trials or (QUICK_TRIALS if quick else DEFAULT_TRIALS)
    ratios = tuple(float(r) for r in (ratios or (FIG27_QUICK_RATIOS if quick else FIG27_RATIOS)))
    params = _cmd_params(SpacecraftParams(redundant_accel=True), sigma_cmd_sim, sigma_cmd_model)
    kw = {
        "gps_to_accel": gps_to_accel,
        "ft_nodes": ft_nodes,
        "scs_pfa": scs_pfa,
        "tune_ratio": tune_ratio,
    }
    main = _fig27_study(params, ratios, trials, seed, **kw)
    report: dict[str, Any] = {
        "thesis": THESIS_FIG27,
        "scs": main["scs"],
        "ft": main["ft"],
        "ft_thresholds": {k: v["threshold"] for k, v in main["ft"]["thresholds"].items()},
        "summary": main["summary"],
        "points": _fig27_points(main),
        "setting": {
            "fault": "accel_x (MIMU)",
            "bias_unit": BIAS_UNIT,
            "ratios": list(ratios),
            "trials": [trials, trials],
            "seed_tuning": seed,
            "seed_fresh": seed + 1,
            **kw,
            "accel_sd": params.accel_sd,
            "accel2_sd": params.accel2_sd,
            "dtype": "float32",
            "sigma_cmd_model": float(sigma_cmd_model),
            "sigma_cmd_sim": float(sigma_cmd_sim),
        },
        "diagnostics": main["diagnostics"],
        "variants": {},
    }
    if _variant_runs(quick, variants):
        report["variants"][f"gps_to_accel={not gps_to_accel}"] = _fig27_study(
            params, ratios, trials, seed, **{**kw, "gps_to_accel": not gps_to_accel}
        )
        other = "accel" if ft_nodes == "ax" else "ax"
        v = _fig27_study(params, ratios, trials, seed, **{**kw, "ft_nodes": other}, methods=("ft",))
        report["variants"][f"ft_nodes={other}"] = {
            "ft": v["ft"],
            "summary": v["summary"],
            "diagnostics": v["diagnostics"],
        }
        fit = THESIS_FIG27["fig20_fit"]
        target = fit["slope"] * scs_pfa + fit["intercept"]
        model = accel_study_model(params, gps_to_accel=gps_to_accel)
        nominal = sampler(model, params, _fault_batch(params, trials, "accel_x", 0.0))
        stat, dof, _ = _node_statistics(model, nominal, trials, seed, pfa=scs_pfa)
        matched = pfa_for_system_rate(stat, dof, target)
        v = _fig27_study(
            params, ratios, trials, seed, **{**kw, "scs_pfa": matched}, methods=("scs",)
        )
        report["variants"]["scs_system_pfa_matched"] = {
            "target_system_pfa": target,
            "node_pfa": matched,
            "scs": v["scs"],
            "summary": v["summary"],
            "diagnostics": v["diagnostics"],
        }
    report["runtime_s"] = time.perf_counter() - start
    return report, _write(report, "fig27", out_dir, _fig27_text(report), _plot_fig27, _fig27_csv)


def _fig27_points(res: dict) -> list[dict]:
    rows = []
    for method in ("scs", "ft"):
        for trials in ("fresh", "tuning"):
            rows += [{"method": method, "trials_set": trials, **p} for p in res[method][trials]]
    return rows


def _fig27_text(r: dict) -> str:
    s = r["setting"]
    thr = ", ".join(f"{k} {v:.5f}" for k, v in r["ft_thresholds"].items())
    tf = ", ".join(f"{k} {v['fom']:.3f}" for k, v in r["ft"]["thresholds"].items())
    lines = [
        f"Fig. 27–28 (thesis §4.4.4): redundant accelerometers, accel_x (MIMU) bias = ratio × "
        f"{BIAS_UNIT}, {s['trials'][0]} + {s['trials'][1]} trials per point; SCS node P(FA) "
        f"{s['scs_pfa']:g}; FT tuned at ratio {s['tune_ratio']:g} on nodes {s['ft_nodes']} "
        f"(others high), gps_to_accel={s['gps_to_accel']}, command σ model "
        f"{s['sigma_cmd_model']:g} / simulated {s['sigma_cmd_sim']:g}",
        f"  FT thresholds (m/s²): {thr}; tuning FOM {tf}",
        "  two trial sets: fresh (scored) and tuning (FT tuned on them, the thesis's practice)",
        "  ratio | set    | SCS: P(FA)  P(MD)   FOM  corr/det corr/all | FT: P(FA)  P(MD)   FOM"
        "  corr/det corr/all",
    ]

    def cells(p: dict) -> str:
        return (
            f"{p['pfa'][0]:.3f}  {p['pmd'][0]:.3f}  {p['fom'][0]:.3f}   "
            f"{p['correct_isolation_detected'][0]:6.1%}   {p['correct_isolation_all'][0]:6.1%}"
        )

    for trials in ("fresh", "tuning"):
        for a, b in zip(r["scs"][trials], r["ft"][trials], strict=True):
            lines.append(f"  {a['ratio']:5g} | {trials:6} |      {cells(a)} |     {cells(b)}")
    t = r["thesis"]
    for key, label in (
        ("scs_fresh", "SCS fresh"),
        ("ft_fresh", "FT fresh"),
        ("ft_tuning", "FT tuning trials"),
    ):
        m = r["summary"][key]
        th = t[key.split("_")[0]]
        ci = m["correct_isolation_detected"]
        lines.append(
            f"  {label}: FOM ≥ 0.95 from ratio {m['fom_acceptable_from_ratio']} (thesis "
            f"{th['fom_acceptable_from_ratio']}); correct isolation {ci[0]:.1%}–{ci[1]:.1%} of "
            f"detected (thesis ≈ {th['correct_isolation']:.0%})"
        )
    for name in ("scs", "ft"):
        lines += _diag_lines(
            f"{name.upper()} at ratio {r['diagnostics']['ratio']:g} (fresh)", r["diagnostics"][name]
        )
    for name, v in r["variants"].items():
        extra = ""
        if "node_pfa" in v:
            extra = (
                f" (node P(FA) {v['node_pfa']:.5f} for system P(FA) {v['target_system_pfa']:.4f})"
            )
        if "ft" in v:
            extra += " FT thresholds " + ", ".join(
                f"{k} {x['threshold']:.5f}" for k, x in v["ft"]["thresholds"].items()
            )
        lines.append(f"  variant {name}{extra}:")
        for key, m in v["summary"].items():
            ci = m["correct_isolation_detected"]
            lines.append(
                f"    {key}: FOM {m['fom'][0]:.3f}–{m['fom'][1]:.3f}, ≥ 0.95 from ratio "
                f"{m['fom_acceptable_from_ratio']}; correct isolation {ci[0]:.1%}–{ci[1]:.1%}"
                " of detected"
            )
    lines.append(f"  ({r['runtime_s']:.1f} s)")
    return "\n".join(lines)


# ----------------------------------------------------------------------------- outputs


_CSV_KEYS = (
    "pfa",
    "pmd",
    "fom",
    "correct_isolation_detected",
    "correct_isolation_all",
    "isolation_failed",
)


def _flat(p: dict, lead: Sequence[str]) -> dict:
    row = {k: p[k] for k in lead if k in p}
    row["nominal"], row["faulty"] = p["trials"]["nominal"], p["trials"]["faulty"]
    for k in _CSV_KEYS:
        row[k], row[f"{k}_lo"], row[f"{k}_hi"] = p[k]
    row["mean_suspects"], row["mean_extra_suspects"] = p["mean_suspects"], p["mean_extra_suspects"]
    for k, v in p.get("expected", {}).items():
        row[f"expected_{k}"] = v
    return row


def _roc_csv(report: dict) -> list[dict]:
    lead = ("imu", "accel_sd", "f_over_env", "env_force_sd", "model_env_force_sd", "node_pfa")
    return [_flat(p, lead) for p in report["points"]]


def _fig27_csv(report: dict) -> list[dict]:
    return [_flat(p, ("method", "trials_set", "ratio", "bias")) for p in report["points"]]


def _plot_roc(report: dict):
    from matplotlib.figure import Figure

    key = "imu" if "imu" in report["points"][0] else "f_over_env"
    groups = list(dict.fromkeys(p[key] for p in report["points"]))
    fig = Figure(figsize=(11, 4.2), layout="constrained")
    roc, iso = fig.subplots(1, 2)
    for g in groups:
        pts = [p for p in report["points"] if p[key] == g]
        label = g.upper() if key == "imu" else f"F/σ_env = {g:g}"
        x = [p["pfa"][0] for p in pts]
        roc.plot(x, [p["pmd"][0] for p in pts], "o-", label=label)
        iso.plot(
            x,
            [p["correct_isolation_detected"][0] for p in pts],
            "o-",
            label=f"{label}, of detected",
        )
        iso.plot(
            x,
            [p["correct_isolation_all"][0] for p in pts],
            "x--",
            alpha=0.7,
            label=f"{label}, of all faulty",
        )
    roc.set(xlabel="P(FA) (system)", ylabel="P(MD)", title="ROC over node P(FA)")
    iso.set(
        xlabel="P(FA) (system)", ylabel="correct isolation", title="faulty sensor among suspects"
    )
    iso.axhline(0.95, color="grey", lw=0.8, ls=":")
    for ax in (roc, iso):
        ax.set_xlim(-0.002, PLOTTED_PFA + 0.005)  # the thesis's range; the rest is in the CSV
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    return fig


def _plot_fig27(report: dict):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 4.2), layout="constrained")
    panels = fig.subplots(1, 2)
    for ax, key, title in zip(
        panels,
        ("fom", "correct_isolation_detected"),
        ("detection FOM (Fig. 27)", "correct isolation (Fig. 28)"),
        strict=True,
    ):
        for method, mark in (("scs", "s"), ("ft", "o")):
            for trials, ls in (("fresh", "-"), ("tuning", "--")):
                pts = report[method][trials]
                ax.plot(
                    [p["ratio"] for p in pts],
                    [p[key][0] for p in pts],
                    mark + ls,
                    label=f"{method.upper()} ({trials} trials)",
                )
        matched = report["variants"].get("scs_system_pfa_matched")
        if matched is not None:
            pts = matched["scs"]["fresh"]
            ax.plot(
                [p["ratio"] for p in pts],
                [p[key][0] for p in pts],
                "s:",
                color="grey",
                label=f"SCS at node P(FA) {matched['node_pfa']:.5f}: the thesis's system P(FA)",
            )
        ax.axhline(0.95, color="grey", lw=0.8, ls=":")
        ax.set(xlabel="fault bias / MIMU σ", title=title)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    return fig


def _write(report: dict, stem: str, out_dir, text: str, plot, rows) -> str:
    """Write stem.json, stem.csv and (with matplotlib) stem.png; returns `text` + paths."""
    if out_dir is None:
        return text
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / f"{stem}.json", out / f"{stem}.csv"]
    paths[0].write_text(json.dumps(report, indent=2, default=_json_default) + "\n")
    table = rows(report)
    with paths[1].open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(dict.fromkeys(k for r in table for k in r)))
        writer.writeheader()
        writer.writerows(table)
    try:
        fig = plot(report)
    except ImportError:
        pass
    else:
        fig.savefig(out / f"{stem}.png", dpi=120)
        paths.append(out / f"{stem}.png")
    return text + "\n  wrote " + ", ".join(str(p) for p in paths)


def _json_default(x: Any) -> Any:
    if isinstance(x, np.generic | np.ndarray | jax.Array):
        return np.asarray(x).tolist()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")
