"""The ROC study of thesis §4.4.3, which Figs. 22–23 and Figs. 24–25 parametrize.

    report, text = fig22("results")   # MIMU vs LN200 ROC over node P(FA)
    report, text = fig24("results")   # F/σ_env = 100 vs 10

One study (`roc`): the accelerometer-fault trials (`scs_jax.studies.accel`) of each
curve swept over node P(FA), a summary over the thesis's plotted range (system P(FA)
≤ 0.1) and per-node diagnostics. Fig. 22's curves are the two IMUs (MIMU, LN200
σ's); Fig. 24's are F/σ_env = 100 and 10 (σ_env 2.16 and 21.6 N: the thrust of one
thruster, 216 N, over the environmental force σ). Each returns its JSON report (also
written to `out_dir/figNN.json`, with a CSV and, when matplotlib is installed, a PNG)
and the printed text, ours beside the thesis's.

P(FA) and P(MD) on the plots are the empirical, system-level rates (a trial is a false
alarm when any node rejects), the thesis's axes; the node P(FA) given to every node is
the sweep variable. Thesis ambiguities, each a parameter with both sides reported:
`gps_to_accel` (see `scs_jax.studies.accel`; True here, nothing is stated) and, for
Fig. 24, `model_env`: "matched" gives the constraint model the simulated σ_env (the
dynamics' Q follows the disturbance); "table2" keeps Table 2's 1 N in the model while
the simulation varies it (§4.4.3 only says it was "simulated" with a varying σ).
`sigma_cmd_model` / `sigma_cmd_sim` (Fig. 22): the command read-back σ the model
assumes and the simulator draws (SPEC §10.3; 0 and 0, exact commands, by default).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from ..apps.spacecraft.params import LN200_ACCEL_SD, SpacecraftParams
from ..apps.spacecraft.scenarios import sampler
from ._common import cmd_params, variant_runs
from ._roc_report import _plot_roc, _roc_csv, _roc_summary, _roc_text
from .accel import (
    BIAS_UNIT,
    DEFAULT_TRIALS,
    FIG22_BIAS,
    QUICK_TRIALS,
    _diagnostics,
    _expected,
    _fault_batch,
    _score,
    accel_study_model,
)
from .report import write_report, wrote

__all__ = [
    "DEFAULT_PFAS",
    "ENV_RATIOS",
    "QUICK_PFAS",
    "THESIS_FIG22",
    "THESIS_FIG24",
    "fig22",
    "fig24",
    "roc",
]

DEFAULT_PFAS = tuple(float(p) for p in np.logspace(-6, -1, 21))
"""Node P(FA) of the ROC sweeps: 1e-6 … 0.1, four per decade (the low end traces the
LN200 and F/σ_env = 10 curves up towards the top of Figs. 22 and 24)."""
QUICK_PFAS = (1e-4, 1e-3, 1e-2, 1e-1)
ENV_RATIOS = (100.0, 10.0)  # F / σ_env of Figs. 24–25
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


class Curve(NamedTuple):
    """One curve of the ROC study: `key` names it in the report; the trials come from
    `sim` (simulator parameters), the model from `believed`; `point` and `summary` are
    the fields added to each point and to its summary; `thesis` the thesis's numbers
    for it (with a claim to check when it has "claim")."""

    key: str
    sim: SpacecraftParams
    believed: SpacecraftParams
    point: dict
    summary: dict
    thesis: dict


def roc(
    curves: Sequence[Curve],
    pfas: Sequence[float],
    trials: int,
    seed: int,
    *,
    gps_to_accel: bool,
    bias: float = FIG22_BIAS,
    sensor: str = "accel_x",
    mode: str = "one_pass",
    diagnostic_pfa: float = 1e-3,
) -> dict[str, Any]:
    """The ROC study: for each curve, `trials` nominal + `trials` faulty trials (a
    `bias` on `sensor`, the same keys of `seed` for every curve and node P(FA)) scored
    at each node P(FA) of `pfas`; its summary; and, in one-pass mode, its per-node
    diagnostics at `diagnostic_pfa`. Returns {"points": [...], curve.key: summary, …,
    "diagnostics": {curve.key: …}}."""
    res: dict[str, Any] = {"points": []}
    for c in curves:
        model = accel_study_model(c.believed, gps_to_accel=gps_to_accel)
        sample = sampler(model, c.sim, _fault_batch(c.sim, trials, sensor, bias))
        pts = [
            {
                "node_pfa": p,
                **_score(model, sample, trials, seed, pfa=p, mode=mode),
                "expected": _expected(c.believed, bias, p, gps_to_accel),
            }
            for p in pfas
        ]
        res["points"] += [{**c.point, **p} for p in pts]
        res[c.key] = {**c.summary, **_roc_summary(pts, c.thesis if "claim" in c.thesis else None)}
        res.setdefault("diagnostics", {})
        if mode != "one_pass":
            continue  # the per-node diagnostics are one-pass's
        res["diagnostics"][c.key] = {
            "node_pfa": diagnostic_pfa,
            **_diagnostics(model, sample, trials, seed, sensor, pfa=diagnostic_pfa),
        }
    return res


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
    curves = []
    for imu, sd in (("mimu", BIAS_UNIT), ("ln200", LN200_ACCEL_SD)):
        params = cmd_params(SpacecraftParams(accel_sd=sd), sigma_cmd_sim, sigma_cmd_model)
        point, summary = (
            {"imu": imu, "accel_sd": sd},
            {"accel_sd": sd, "bias_over_sd": FIG22_BIAS / sd},
        )
        curves.append(Curve(imu, params, params, point, summary, THESIS_FIG22[imu]))

    def study(g: bool) -> dict:
        return roc(
            curves, pfas, trials, seed, gps_to_accel=g, mode=mode, diagnostic_pfa=diagnostic_pfa
        )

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
    if variant_runs(quick, variants):
        report["variants"][f"gps_to_accel={not gps_to_accel}"] = study(not gps_to_accel)
    report["runtime_s"] = time.perf_counter() - start
    s = report["setting"]
    head = (
        f"Fig. 22–23 (thesis §4.4.3): accel_x bias {s['bias']:.5f} m/s² (9 × 0.00212), "
        f"{s['trials'][0]} nominal + {s['trials'][1]} faulty trials per point, seed {s['seed']}, "
        f"gps_to_accel={s['gps_to_accel']}, command σ model {s['sigma_cmd_model']:g} / "
        f"simulated {s['sigma_cmd_sim']:g}"
    )
    shown = [
        (
            imu,
            "imu",
            imu,
            imu.upper(),
            f"{imu.upper()} (σ {report[imu]['accel_sd']:.5f} m/s², bias "
            f"{report[imu]['bias_over_sd']:.2f} σ)",
        )
        for imu in ("mimu", "ln200")
    ]
    return _written(report, "fig22", out_dir, _roc_text(report, head, shown))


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
        curves = []
        for ratio in ENV_RATIOS:
            key = f"f_env_{ratio:g}"
            sim = base.replace(env_force_sd=base.thrust_nominal / ratio)
            believed = sim if env_mode == "matched" else base
            env = {"env_force_sd": sim.env_force_sd, "model_env_force_sd": believed.env_force_sd}
            point = {"f_over_env": ratio, **env}
            curves.append(Curve(key, sim, believed, point, env, THESIS_FIG24[key]))
        return roc(
            curves, pfas, trials, seed, gps_to_accel=gps_to_accel, diagnostic_pfa=diagnostic_pfa
        )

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
    if variant_runs(quick, variants):
        other = "table2" if model_env == "matched" else "matched"
        report["variants"][f"model_env={other}"] = study(other)
    report["runtime_s"] = time.perf_counter() - start
    s = report["setting"]
    head = (
        f"Fig. 24–25 (thesis §4.4.3): accel_x bias {s['bias']:.5f} m/s² (MIMU), F = "
        f"{s['thrust']:g} N, {s['trials'][0]} + {s['trials'][1]} trials per point, seed "
        f"{s['seed']}, model_env={s['model_env']}, gps_to_accel={s['gps_to_accel']}"
    )
    shown = []
    for ratio in ENV_RATIOS:
        key = f"f_env_{ratio:g}"
        title = (
            f"F/σ_env = {ratio:g} (σ_env {report[key]['env_force_sd']:g} N; model "
            f"{report[key]['model_env_force_sd']:g} N)"
        )
        shown.append((key, "f_over_env", ratio, f"F/σ_env {ratio:g}", title))
    return _written(report, "fig24", out_dir, _roc_text(report, head, shown))


def _written(report: dict, stem: str, out_dir, text: str) -> tuple[dict, str]:
    if out_dir is not None:
        text += wrote(write_report(report, stem, out_dir, rows=_roc_csv, plot=_plot_roc))
    return report, text
