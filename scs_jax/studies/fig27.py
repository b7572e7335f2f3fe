"""Figs. 26–28 of thesis §4.4.4: redundant accelerometers, SCS against tuned FT.

    report, text = fig27("results")

The redundant model has a MIMU and an LN200 accelerometer per axis; the fault is a bias
`ratio × 0.00212` on the MIMU x channel, ratio 5…10. SCS runs at node P(FA) 0.007
everywhere; FT at the thresholds of §4.4.4, each tuned node at its best empirical FOM
(`ft_node_thresholds`), every other node "set high". Thesis ambiguities, each a
parameter: `gps_to_accel` (False here: stated; see `scs_jax.studies.accel`); Fig. 26's
tuned nodes (`ft_nodes`): "ax" tunes the x acceleration node only (every other node is
unaffected by the fault, or is "affected but set high"); "accel" also tunes ay and az,
each for the same bias on its own MIMU channel; SCS's node P(FA) of 0.007 (`scs_pfa`):
a variant uses instead the node P(FA) at which our system P(FA) equals what 0.007 gave
the thesis (Fig. 20: 2.9 × 0.007 + 0.00015); the command read-back σ (SPEC §10.3),
`sigma_cmd_sim` and `sigma_cmd_model`, both 0 by default.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax.numpy as jnp
import numpy as np

from ..apps.spacecraft.params import AXES, SpacecraftParams
from ..apps.spacecraft.scenarios import sampler
from ..consistency import FixedThreshold
from ..model import CompiledModel
from ..stats import chi2_sf
from ._common import cmd_params, variant_runs
from ._fig27_report import _fig27_csv, _fig27_points, _fig27_summary, _fig27_text, _plot_fig27
from .accel import (
    BIAS_UNIT,
    DEFAULT_TRIALS,
    QUICK_TRIALS,
    _diagnostics,
    _expected,
    _fault_batch,
    _node_statistics,
    _score,
    accel_study_model,
)
from .report import write_report, wrote
from .single_node import optimal_ft_threshold

__all__ = [
    "FIG27_RATIOS",
    "THESIS_FIG27",
    "fig27",
    "ft_node_thresholds",
    "pfa_for_system_rate",
]

FIG27_RATIOS = (5.0, 6.0, 7.0, 8.0, 9.0, 10.0)
FIG27_QUICK_RATIOS = (5.0, 8.0, 10.0)
HIGH = math.inf  # FT threshold of a node "set high": it never rejects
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


def ft_node_thresholds(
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
        tuned = ft_node_thresholds(model, params, nodes, tune_ratio * BIAS_UNIT, trials, seed)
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
    everywhere against FT tuned at `tune_ratio` (`ft_node_thresholds`).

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
    params = cmd_params(SpacecraftParams(redundant_accel=True), sigma_cmd_sim, sigma_cmd_model)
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
    if variant_runs(quick, variants):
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
    text = _fig27_text(report)
    if out_dir is not None:
        text += wrote(write_report(report, "fig27", out_dir, rows=_fig27_csv, plot=_plot_fig27))
    return report, text
