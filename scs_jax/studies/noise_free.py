"""The noise-free validation of thesis §4.4: every single fault at tiny noise, its
suspect set in the Fig. 16 and Fig. 17 models.

    report, text = noise_free("results")

Returns its JSON report (also written to `out_dir/noise_free.json`, with a CSV, a
Markdown table and, when matplotlib is installed, a PNG) and the printed text.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ..apps.spacecraft import faults as F
from ..apps.spacecraft.model import spacecraft_model
from ..apps.spacecraft.params import AXES, N_THRUSTERS, SpacecraftParams
from ..apps.spacecraft.scenarios import sampler
from ..montecarlo import diagnosed_chunks
from ..suspensions import candidate_masks
from .report import write_report, wrote

__all__ = ["NOISE_FREE_BIAS", "noise_free", "noise_free_markdown", "noise_free_params"]

NOISE_FREE_SCALE, NOISE_FREE_PFA, NOISE_FREE_CHUNK = 1e-6, 1e-6, 64
NOISE_FREE_BIAS = {"cmd": 0.5, "temp": 50.0, "accel": 9 * 0.00212, "gps": 5.0}
"""Biases of the noise-free study: command read-back 0.5, temperature 50 K,
accelerometer 9 × 0.00212 m/s² (§4.4.3's fault), GPS 5 m."""


def noise_free_params(scale: float) -> SpacecraftParams:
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
    params = noise_free_params(scale)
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
            for _, diag, fy in diagnosed_chunks(
                model,
                sample,
                len(rows),
                seed=seed,
                chunk_size=NOISE_FREE_CHUNK,
                pad_to=NOISE_FREE_CHUNK,
                pfa=pfa,
                mode=mode,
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
        paths = write_report(
            report,
            "noise_free",
            out_dir,
            rows=_noise_free_rows,
            plot=_plot_noise_free,
            markdown=noise_free_markdown(report),
        )
        text += wrote(paths)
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
