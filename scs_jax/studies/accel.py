"""The accelerometer-fault setting of thesis §4.4.3–4.4.4 (Figs. 22–28), shared by the
ROC study (`scs_jax.studies.roc`), Fig. 27 (`scs_jax.studies.fig27`) and the command-σ
sweep: the bias unit, the model, the node σ's and the expected λ, the interleaved
nominal/faulty trials, their scoring and the per-node diagnostics.

The fault is a step bias on the x accelerometer. §4.4.3: "The bias was equal to 9 times
the nominal accelerometer noise standard deviation given in Table 2", so 9 × 0.00212
m/s² for both IMUs (2.75 σ of the LN200). Every point is `trials` nominal + `trials`
faulty trials (thesis: 1000 + 1000), interleaved and run by `montecarlo.run`, with the
Wilson intervals of `montecarlo.metrics`. Isolation is scored over detected faulty
trials and over all faulty trials (SPEC §10.9): "correct" means the biased
accelerometer is among the suspects.

`gps_to_accel`: the model as built (Fig. 16, Eqs. 4.25–4.26) sends the GPS position
back through the integrator, so each acceleration node holds a fourth value
`2(r − r0 − v0 dt)/dt²` of σ 2.4 m/s². §4.4.4 says its redundant model had "3
measurements at the accelerometer nodes, originating from the 2 sensors and a forward
propagated value": no such value. False builds that model (integrators without Eq.
4.25). It matters little to SCS (the value has weight ≈ 0; it costs a dof) and decides
FT, whose max − min ignores variances.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence

import numpy as np

from ..apps.spacecraft import faults as F
from ..apps.spacecraft.model import spacecraft_model
from ..apps.spacecraft.params import SpacecraftParams, force_directions, sensor_names
from ..diagnosis import detect, diagnose
from ..model import CompiledModel
from ..montecarlo import chunks, metrics, run
from ..stats import expected_pmd, noncentrality

__all__ = ["BIAS_UNIT", "FIG22_BIAS", "accel_node_sigmas", "accel_study_model"]

BIAS_UNIT = 0.00212
"""m/s²: Table 2's accelerometer σ (MIMU); §4.4.3's bias is 9 × this, §4.4.4's ratio × this."""
DEFAULT_TRIALS, QUICK_TRIALS = 1000, 100
MAX_CHUNK = 2000  # trials per diagnose call (nominal and faulty interleaved)
FIG22_BIAS = 9 * BIAS_UNIT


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


def _chunks(model: CompiledModel, sample, trials: int, seed: int):
    """`run`'s chunks of the 2·trials trials (`montecarlo.chunks`: the same keys, the
    last chunk padded): (readings, faulty [size], n counted)."""
    for _, n, t in chunks(model, sample, 2 * trials, seed=seed, chunk_size=_chunk(trials)):
        yield np.asarray(t.readings), np.asarray(t.faulty).any(axis=1), n


def _node_statistics(model, sample, trials: int, seed: int, **detect_kwargs):
    """Unsuspended node statistics of all 2·trials trials: (statistic, dof [n, n_nodes],
    faulty [n])."""
    stat, dof, faulty = [], [], []
    for readings, f, n in _chunks(model, sample, trials, seed):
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
    readings, faulty, n = next(_chunks(model, sample, trials, seed))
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
