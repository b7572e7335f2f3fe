"""The hierarchical spacecraft (thesis §2.2.3, Fig. 16 with each thruster a subsystem):
isolation to the faulty part inside a thruster, hierarchical against flat.

    python benchmarks/hierarchy.py [--quick] [--trials N] [--seed S] [--pfa P] [--out DIR]

Model: `scs_jax.apps.spacecraft.hierarchical.hierarchical_spacecraft()`: Fig. 16's model
at the top; inside each thruster a valve (command → chamber pressure) and a chamber
(pressure → forces, temperature) with an internal pressure sensor (σ `PRESSURE_SD`, 1 %
of nominal); the command and temperature sensors are shared with the top level.

- hierarchical: `diagnose_hierarchy(h, readings, pfa=P)` (descend="suspect": every
  thruster that is a top-level suspect is diagnosed inside, on those trials only).
- flat: `scs_jax.diagnose(flatten(h), readings, pfa=P)`: one model with 22 thruster
  parts instead of 11 thrusters, the same readings.

Fault classes, each on every thruster in turn (`--trials` trials per thruster): valve
stuck closed (pressure 0, no thrust), chamber failed (valve open, pressure nominal, no
thrust), and a +0.1 pressure-sensor bias (10 σ; internal, so invisible to the top
level: it shows what the hierarchy cannot do); plus nominal trials (false alarms). Per
class and method: detection; correct isolation = the faulty part's path
("thruster_5/valve") among the suspects; "part resolved" = correct, and the same
thruster's other part not a suspect (valve told from chamber; for the pressure bias,
the pressure sensor told from the valve); mean suspects over the
detected trials; candidates evaluated per trial (hierarchical: the top model's on its
detected trials plus each descended sub-model's where it detected; flat: its candidate
count on its detected trials). Rates carry 95 % Clopper-Pearson intervals
(`scipy.stats.binomtest(...).proportion_ci()`). Speed: diagnoses/s of each method over
the whole batch (every class at once, one batch shape), best of 3 timed passes after a
first, compiling pass, taken in turn; compile s = first − best. The persistent
compilation cache is left off (`SCS_JAX_CACHE=0` unless the caller sets it), so compile
times are real. Readings float32.

Writes hierarchy.json and (with matplotlib) hierarchy.png into DIR (default
results/hierarchy), and prints a table.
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
from scs_jax.apps.spacecraft import N_THRUSTERS, THRUSTER_NAMES, SpacecraftParams
from scs_jax.apps.spacecraft.hierarchical import (
    PRESSURE_SD,
    chamber_failed,
    concat_inside,
    hierarchical_spacecraft,
    no_inside_fault,
    pressure_bias,
    simulate_hierarchical,
    valve_stuck,
)
from scs_jax.hierarchy import diagnose_hierarchy, flatten
from scs_jax.montecarlo import trial_keys

DEFAULT_TRIALS, QUICK_TRIALS = 100, 16  # per thruster and class
REPEATS = 3
BIAS = 0.1
CLASSES = ("valve", "chamber", "pressure")


def _ci(k: int, n: int) -> list[float]:
    """[k/n, lo, hi]: the rate and its 95 % Clopper-Pearson interval (NaNs when n = 0)."""
    if n == 0:
        return [float("nan")] * 3
    ci = binomtest(int(k), int(n)).proportion_ci(confidence_level=0.95, method="exact")
    return [k / n, float(ci.low), float(ci.high)]


def _faults(trials: int, params):
    """The batch (nominal, then each class over thrusters 1..11), and per trial its
    class label and faulty thruster index (-1 nominal)."""
    make = {
        "valve": lambda i: valve_stuck(trials, i, params),
        "chamber": lambda i: chamber_failed(trials, i, params),
        "pressure": lambda i: pressure_bias(trials, i, BIAS, params),
    }
    parts = [no_inside_fault(N_THRUSTERS * trials, params)]
    label = ["nominal"] * (N_THRUSTERS * trials)
    thruster = [-1] * (N_THRUSTERS * trials)
    for cls in CLASSES:
        for i in range(1, N_THRUSTERS + 1):
            parts.append(make[cls](i))
            label += [cls] * trials
            thruster += [i - 1] * trials
    return concat_inside(*parts), np.array(label), np.array(thruster)


def _score(suspects, detected, names, evaluated, label, thruster) -> dict:
    sus, det = np.asarray(suspects), np.asarray(detected)
    col = {n: k for k, n in enumerate(names)}
    out = {
        "nominal": {"false_alarm": _ci(det[label == "nominal"].sum(), (label == "nominal").sum())}
    }
    out["nominal"]["candidates_per_trial"] = float(evaluated[label == "nominal"].mean())
    for cls in CLASSES:
        rows = np.flatnonzero(label == cls)
        other = {"valve": "chamber", "chamber": "valve", "pressure": "valve"}[cls]
        part = {"valve": "valve", "chamber": "chamber", "pressure": "pressure"}[cls]
        right = np.array([sus[t, col[f"{THRUSTER_NAMES[thruster[t]]}/{part}"]] for t in rows])
        wrong = np.array([sus[t, col[f"{THRUSTER_NAMES[thruster[t]]}/{other}"]] for t in rows])
        d = det[rows]
        out[cls] = {
            "detection": _ci(d.sum(), rows.size),
            "correct_isolation": _ci(right.sum(), rows.size),
            "part_resolved": _ci((right & ~wrong).sum(), rows.size),
            "mean_suspects": float(sus[rows][d].sum(axis=1).mean()) if d.any() else float("nan"),
            "candidates_per_trial": float(evaluated[rows].mean()),
        }
    return out


def _timed(runs: dict, x) -> tuple[dict, dict]:
    results, first, best = {}, {}, {}
    for name, run in runs.items():
        start = time.perf_counter()
        results[name] = jax.block_until_ready(run(x))
        first[name], best[name] = time.perf_counter() - start, np.inf
    for _ in range(REPEATS):
        for name, run in runs.items():
            start = time.perf_counter()
            jax.block_until_ready(run(x))
            best[name] = min(best[name], time.perf_counter() - start)
    timing = {
        name: {
            "trials": int(x.shape[0]),
            "first_pass_s": first[name],
            "best_s": best[name],
            "compile_s": first[name] - best[name],
            "diagnoses_per_s": x.shape[0] / best[name],
        }
        for name in runs
    }
    return results, timing


def study(trials: int, seed: int, pfa: float) -> dict:
    params = SpacecraftParams()
    h = hierarchical_spacecraft(params)
    flat = flatten(h)
    inside, label, thruster = _faults(trials, params)
    x = simulate_hierarchical(params, trial_keys(seed, inside.n_trials), inside)
    runs = {
        "hierarchical": lambda z: diagnose_hierarchy(h, z, pfa=pfa),
        "flat": lambda z: scs_jax.diagnose(flat, z, pfa=pfa),
    }
    results, timing = _timed(runs, x)
    hd, fd = results["hierarchical"], results["flat"]
    flat_eval = np.asarray(fd.detected) * len(flat.candidate_names)
    descended = np.asarray(hd.descended)
    return {
        "setting": {
            "model": "hierarchical_spacecraft(SpacecraftParams()); flat = flatten(h)",
            "classes": {
                "valve": "valve stuck closed (simulator stuck_off; pressure 0)",
                "chamber": "chamber failed (valve open, pressure nominal, no thrust, no heat)",
                "pressure": f"pressure sensor bias +{BIAS} (nominal units)",
            },
            "pressure_sd": PRESSURE_SD,
            "trials_per_thruster_and_class": trials,
            "trials": int(x.shape[0]),
            "seed": seed,
            "pfa": pfa,
            "descend": "suspect",
            "dtype": str(x.dtype),
            "candidates": {
                "top": len(h.entries[0]),
                "per_thruster_sub_model": len(h.entries[1]),
                "flat": len(flat.candidate_names),
            },
            "device": str(jax.devices()[0]),
        },
        "hierarchical": _score(
            hd.suspects,
            hd.detected,
            hd.path_names,
            np.asarray(hd.candidates_evaluated),
            label,
            thruster,
        ),
        "flat": _score(fd.suspects, fd.detected, flat.candidate_names, flat_eval, label, thruster),
        "descents_per_detected_trial": float(
            descended.sum() / max(int(np.asarray(hd.detected).sum()), 1)
        ),
        "timing": timing,
    }


def _fmt(r) -> str:
    return f"{r[0]:.3f} [{r[1]:.3f}, {r[2]:.3f}]"


def report(res: dict) -> str:
    lines = [
        f"{'class':<9} {'method':<13} {'detection':>22} {'correct part':>22} "
        f"{'valve/chamber told':>22} {'suspects':>8} {'cand/trial':>10}"
    ]
    for cls in CLASSES:
        for m in ("hierarchical", "flat"):
            r = res[m][cls]
            lines.append(
                f"{cls:<9} {m:<13} {_fmt(r['detection']):>22} {_fmt(r['correct_isolation']):>22} "
                f"{_fmt(r['part_resolved']):>22} {r['mean_suspects']:>8.2f} "
                f"{r['candidates_per_trial']:>10.1f}"
            )
    for m in ("hierarchical", "flat"):
        r = res[m]["nominal"]
        lines.append(
            f"{'nominal':<9} {m:<13} false alarm {_fmt(r['false_alarm'])}, "
            f"{r['candidates_per_trial']:.1f} candidates/trial"
        )
    t = res["timing"]
    ratio = t["hierarchical"]["diagnoses_per_s"] / t["flat"]["diagnoses_per_s"]
    lines.append(
        "speed: "
        + ", ".join(
            f"{m} {v['diagnoses_per_s']:,.0f} diagnoses/s (compile {v['compile_s']:.1f} s)"
            for m, v in t.items()
        )
        + f"; ratio hierarchical/flat {ratio:.2f}"
    )
    return "\n".join(lines)


def plot(res: dict, path: Path) -> bool:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    width = 0.38
    for k, m in enumerate(("hierarchical", "flat")):
        vals = [res[m][c]["part_resolved"] for c in CLASSES]
        mid = np.array([v[0] for v in vals])
        err = np.array([[v[0] - v[1] for v in vals], [v[2] - v[0] for v in vals]])
        axes[0].bar(np.arange(3) + (k - 0.5) * width, mid, width, yerr=err, label=m, capsize=3)
        cand = [res[m][c]["candidates_per_trial"] for c in (*CLASSES, "nominal")]
        axes[1].bar(np.arange(4) + (k - 0.5) * width, cand, width, label=m)
    axes[0].set_xticks(range(3), CLASSES)
    axes[0].set_ylabel("faulty part isolated, other part cleared")
    axes[0].set_ylim(0, 1.05)
    axes[1].set_xticks(range(4), (*CLASSES, "nominal"))
    axes[1].set_ylabel("candidates evaluated per trial")
    for ax in axes:
        ax.legend()
    fig.suptitle("Hierarchical spacecraft: thrusters as valve + chamber sub-models")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help=f"{QUICK_TRIALS} trials per thruster")
    ap.add_argument("--trials", type=int, default=None, help="trials per thruster and class")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--pfa", type=float, default=0.01)
    ap.add_argument("--out", type=Path, default=Path("results/hierarchy"))
    args = ap.parse_args(argv)
    os.environ.setdefault("SCS_JAX_CACHE", "0")  # compile times measured, not loaded
    trials = args.trials or (QUICK_TRIALS if args.quick else DEFAULT_TRIALS)
    res = study(trials, args.seed, args.pfa)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "hierarchy.json").write_text(json.dumps(res, indent=2))
    print(report(res))
    if plot(res, args.out / "hierarchy.png"):
        print(f"wrote {args.out / 'hierarchy.json'} and hierarchy.png")
    else:
        print(f"wrote {args.out / 'hierarchy.json'} (no matplotlib: no plot)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
