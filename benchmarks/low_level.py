"""Thesis §3.1.2, Fig. 9 on the spacecraft: low-level checks of the redundant
accelerometers before SCS, against today's flat model.

    python benchmarks/low_level.py [--quick] [--trials N] [--seed S] [--pfa P] [--out DIR]

Vehicle: `SpacecraftParams(redundant_accel=True)`: per axis a MIMU accelerometer
`accel_k` (σ accel_sd = 0.00212 m/s²) and an LN200 `accel2_k` (σ accel2_sd = 0.00693)
at node `ak`; the model is Fig. 27's (`accel_study_model(..., gps_to_accel=False)`,
§4.4.4: the acceleration node holds the two accelerometers and the dynamics' forward
value). Fault: a step bias on accel_x of ratio × accel_sd, ratios 2, 4, 6, 8, 10.

- flat: `scs_jax.diagnose` on that model (both accelerometers separate sensors at ak).
- staged: `LowLevelStage(model, {"accel_a{k}": ("accel_k", "accel2_k")})`: each duplex
  is checked first (chi-square, dof 1), SCS runs on the reduced model where the pair is
  one sensor of σ 1/sqrt(1/σ1² + 1/σ2²) = 0.00203 m/s². A duplex cannot isolate: a
  rejection makes both accelerometers suspects.

One P(FA), `--pfa` (default 0.01), for every SCS node test and every set test. Per
point: detection rate, correct isolation (accel_x among the suspects) over the faulty
trials and over the detected ones, mean suspects over detected faulty trials, and the
false-alarm rate on nominal trials, each rate with its 95 % Clopper-Pearson interval
(`scipy.stats.binomtest(...).proportion_ci()`). Computation: diagnoses/s of each over
the whole sweep (nominal + every ratio, one batch shape), timed `REPEATS` times after a
first, compiling, pass (best kept; compile time = first pass − best; the repeats
alternate flat and staged, so both see the same load), and candidates evaluated per
trial: flat, its candidate count on the trials it detected; staged, the reduced model's
candidate count on the trials its SCS detected (the low-level checks cost one WLS and m
leave-one-out fits per set, not counted). Nominal trials use keys of
`seed`, faulty ones keys of seed + 1 (the same noise at every ratio). Readings float32.

What it shows (default run, 2000 + 2000 trials per ratio, P(FA) 0.01;
docs/results_hierarchy.md): a duplex cannot isolate, so the biased fused value (0.91 of
the bias, the MIMU's weight) still reaches SCS, which from ratio 8 on detects on every
trial the set rejected: no candidates are saved beyond the smaller model (46 against 49). The
set's test is local, so a false alarm elsewhere no longer hides accel_x (correct
isolation 0.943 against 0.849 at ratio 10), but the reduced node ax has one dof fewer
(the fused value against the dynamics), so SCS cannot tell the accelerometers from the
x thrust chain: about 8 suspects against 3 to 6. The set tests add false alarms (system
rate 0.184 against 0.159). The thesis's saving needs ≥ 3 sensors per set, where the low
level isolates and SCS sees a consistent value.

Writes low_level.json and (with matplotlib) low_level.png into DIR (default
results/low_level) and prints a summary table. The persistent compilation cache is left
off (`SCS_JAX_CACHE=0` unless the caller sets it), so the compile times are real.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import jax
import numpy as np
from scipy.stats import binomtest

import scs_jax
from scs_jax.apps.spacecraft import SpacecraftParams, no_fault, sensor_bias, sensor_names
from scs_jax.apps.spacecraft.scenarios import sampler
from scs_jax.low_level import LowLevelStage
from scs_jax.montecarlo import trial_keys
from scs_jax.studies.accel import accel_study_model

RATIOS = (2.0, 4.0, 6.0, 8.0, 10.0)
DEFAULT_TRIALS, QUICK_TRIALS = 2000, 500
REPEATS = 5
SENSOR = "accel_x"


def _ci(k: int, n: int) -> list[float]:
    """[k/n, lo, hi]: the rate and its 95 % Clopper-Pearson interval (NaNs when n = 0)."""
    if n == 0:
        return [float("nan")] * 3
    ci = binomtest(int(k), int(n)).proportion_ci(confidence_level=0.95, method="exact")
    return [k / n, float(ci.low), float(ci.high)]


def _batches(model, params, trials: int, seed: int) -> dict[str, np.ndarray]:
    """{"nominal": [trials, n_sensors], "ratio r": ...} float32 readings in model order."""
    names = sensor_names(params)
    out = {}
    for label, faults, s in [("nominal", no_fault(trials, sensors=names), seed)] + [
        (f"{r:g}", sensor_bias(trials, SENSOR, r * params.accel_sd, sensors=names), seed + 1)
        for r in RATIOS
    ]:
        sample = sampler(model, params, faults)
        out[label] = np.asarray(sample(trial_keys(s, trials), np.arange(trials)).readings)
    return out


def _score(detected, suspects, scs_detected, names, n_cand, faulty: bool) -> dict:
    det = np.asarray(detected)
    sus = np.asarray(suspects)
    n = det.size
    if not faulty:
        return {"false_alarm": _ci(det.sum(), n), "candidates_per_trial": n_cand * scs_detected}
    correct = sus[:, names.index(SENSOR)]
    return {
        "detection": _ci(det.sum(), n),
        "correct_isolation_all": _ci(correct.sum(), n),
        "correct_isolation_detected": _ci((correct & det).sum(), det.sum()),
        "mean_suspects": float(sus[det].sum(axis=1).mean()) if det.any() else float("nan"),
        "candidates_per_trial": n_cand * scs_detected,
    }


def _sweep(run, batches):
    out = {k: run(z) for k, z in batches.items()}
    jax.block_until_ready(out)
    return out


def _timed(runs: dict, batches) -> tuple[dict, dict]:
    """Each run's results and timing: a first (compiling) pass each, then `REPEATS`
    passes taken in turn (flat, staged, flat, ...), so both see the same machine load."""
    results, first, best = {}, {}, {}
    for name, run in runs.items():
        start = time.perf_counter()
        results[name] = _sweep(run, batches)
        first[name], best[name] = time.perf_counter() - start, np.inf
    for _ in range(REPEATS):
        for name, run in runs.items():
            start = time.perf_counter()
            _sweep(run, batches)
            best[name] = min(best[name], time.perf_counter() - start)
    n = sum(len(z) for z in batches.values())
    timing = {
        name: {
            "trials": n,
            "first_pass_s": first[name],
            "best_s": best[name],
            "compile_s": first[name] - best[name],
            "diagnoses_per_s": n / best[name],
        }
        for name in runs
    }
    return results, timing


def study(trials: int, seed: int, pfa: float) -> dict:
    params = SpacecraftParams(redundant_accel=True)
    model = accel_study_model(params, gps_to_accel=False)
    sets = {f"accel_a{k}": (f"accel_{k}", f"accel2_{k}") for k in "xyz"}
    stage = LowLevelStage(model, sets, pfa=pfa)
    batches = _batches(model, params, trials, seed)

    runs = {
        "flat": lambda z: scs_jax.diagnose(model, z, pfa=pfa),
        "staged": lambda z: stage.diagnose(z, pfa=pfa),
    }
    results, timing = _timed(runs, batches)
    flat, staged = results["flat"], results["staged"]
    n_flat, n_red = len(model.candidate_names), len(stage.reduced.candidate_names)
    points = {"flat": {}, "staged": {}}
    for label in batches:
        faulty = label != "nominal"
        f, s = flat[label], staged[label]
        points["flat"][label] = _score(
            f.detected,
            f.suspects,
            float(np.mean(f.detected)),
            f.candidate_names,
            n_flat,
            faulty,
        )
        low_reject = np.any([np.asarray(ll.reject) for ll in s.low_level.values()], axis=0)
        points["staged"][label] = {
            **_score(
                s.detected,
                s.suspects,
                float(np.mean(s.scs.detected)),
                s.candidate_names,
                n_red,
                faulty,
            ),
            "low_level_reject": float(low_reject.mean()),
            "low_level_only": float((low_reject & ~np.asarray(s.scs.detected)).mean()),
        }
    return {
        "setting": {
            "model": "accel_study_model(SpacecraftParams(redundant_accel=True), "
            "gps_to_accel=False)",
            "sets": {k: list(v) for k, v in sets.items()},
            "fault": f"step bias on {SENSOR} = ratio × accel_sd",
            "accel_sd": params.accel_sd,
            "accel2_sd": params.accel2_sd,
            "fused_sd": float(
                stage.reduced.sensor_sigma[stage.reduced.sensor_names.index("accel_ax")]
            ),
            "ratios": list(RATIOS),
            "trials": {"nominal": trials, "faulty_per_ratio": trials},
            "seed_nominal": seed,
            "seed_faulty": seed + 1,
            "pfa": {"scs_node": pfa, "low_level_set": pfa},
            "dtype": "float32",
            "candidates": {"flat": n_flat, "staged_reduced": n_red},
            "device": str(jax.devices()[0]),
        },
        "points": points,
        "timing": {**timing, "repeats": REPEATS},
    }


def _table(r: dict) -> str:
    s, t = r["setting"], r["timing"]
    lines = [
        f"Fig. 9 low-level stage on the redundant-accelerometer spacecraft: bias on {SENSOR} = "
        f"ratio × {s['accel_sd']} m/s²; {s['trials']['nominal']} nominal + "
        f"{s['trials']['faulty_per_ratio']} faulty trials per ratio; P(FA) {s['pfa']['scs_node']}"
        " per node and per set; 95 % Clopper-Pearson",
        "  ratio | method | detection            | correct/all          | correct/det | "
        "suspects | candidates/trial | set rejects (no SCS detection)",
    ]
    for ratio in [f"{x:g}" for x in s["ratios"]]:
        for m in ("flat", "staged"):
            p = r["points"][m][ratio]
            d, c = p["detection"], p["correct_isolation_all"]
            cd = p["correct_isolation_detected"][0]
            extra = ""
            if m == "staged":
                extra = f" | {p['low_level_reject']:.3f} ({p['low_level_only']:.3f})"
            lines.append(
                f"  {ratio:>5} | {m:6} | {d[0]:.3f} [{d[1]:.3f}, {d[2]:.3f}] | "
                f"{c[0]:.3f} [{c[1]:.3f}, {c[2]:.3f}] |       {cd:.3f} |    "
                f"{p['mean_suspects']:5.2f} | {p['candidates_per_trial']:16.2f}{extra}"
            )
    for m in ("flat", "staged"):
        p = r["points"][m]["nominal"]
        fa = p["false_alarm"]
        extra = f", a set rejects {p['low_level_reject']:.4f}" if m == "staged" else ""
        lines.append(
            f"  nominal {m:6}: false alarm {fa[0]:.4f} [{fa[1]:.4f}, {fa[2]:.4f}], candidates/"
            f"trial {p['candidates_per_trial']:.2f}{extra}"
        )
    for m in ("flat", "staged"):
        x = t[m]
        lines.append(
            f"  {m:6}: {x['diagnoses_per_s']:,.0f} diagnoses/s (best of {t['repeats']} over "
            f"{x['trials']} trials: {x['best_s'] * 1e3:.0f} ms); compile {x['compile_s']:.1f} s"
        )
    lines.append(f"  device {s['device']}")
    return "\n".join(lines)


def _plot(r: dict, path: Path) -> bool:
    try:
        from matplotlib.figure import Figure
    except ImportError:
        return False
    fig = Figure(figsize=(13, 4), layout="constrained")
    axes = fig.subplots(1, 3)
    ratios = r["setting"]["ratios"]
    for m, mark in (("flat", "o-"), ("staged", "s--")):
        pts = [r["points"][m][f"{x:g}"] for x in ratios]
        for ax, key in zip(axes[:2], ("detection", "correct_isolation_all"), strict=True):
            v = np.array([p[key] for p in pts])
            ax.errorbar(
                ratios,
                v[:, 0],
                yerr=[v[:, 0] - v[:, 1], v[:, 2] - v[:, 0]],
                fmt=mark,
                capsize=3,
                label=m,
            )
        axes[2].plot(ratios, [p["mean_suspects"] for p in pts], mark, label=m)
    for ax, title in zip(
        axes,
        ("detection rate", "accel_x among suspects (all faulty)", "mean suspects (detected)"),
        strict=True,
    ):
        ax.set(xlabel="bias / accel_sd", title=title)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.savefig(path, dpi=120)
    return True


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help=f"{QUICK_TRIALS} trials per point")
    parser.add_argument(
        "--trials", type=int, help=f"nominal trials, and faulty trials per ratio ({DEFAULT_TRIALS})"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--pfa", type=float, default=0.01, help="P(FA) per node and per set")
    parser.add_argument("--out", default="results/low_level", help="output folder")
    args = parser.parse_args(argv)
    os.environ.setdefault("SCS_JAX_CACHE", "0")  # compile times measured, not loaded
    if args.trials is not None and args.trials < 1:
        parser.error(f"--trials must be >= 1; got {args.trials}")
    if not 0 < args.pfa < 1:
        parser.error(f"--pfa must lie in (0, 1); got {args.pfa}")
    trials = args.trials or (QUICK_TRIALS if args.quick else DEFAULT_TRIALS)
    start = time.perf_counter()
    report = study(trials, args.seed, args.pfa)
    report["runtime_s"] = time.perf_counter() - start
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "low_level.json").write_text(json.dumps(report, indent=2) + "\n")
    wrote = [out / "low_level.json"] + (
        [out / "low_level.png"] if _plot(report, out / "low_level.png") else []
    )
    print(_table(report))
    print(f"  wrote {', '.join(map(str, wrote))}; total {report['runtime_s']:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
