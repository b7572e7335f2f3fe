"""Per-node P(FA) tuning on the spacecraft (issue #5): uniform vs tuned vs FT, held out.

    python benchmarks/tuning.py [--quick] [--out DIR] [--seed S] [--nominal N]
        [--per-mode M] [--steps K] [--bound B]

A mix of five fault modes, equal weights (Eq. 3.5), magnitudes near the detection limit:
thruster 5 stuck off, thruster 9 stuck on (commanded off, SPEC §10.8), accelerometer x
+4.5 σ, accelerometer z +4 σ, the GPS box (all three axes) +3.5 σ. Every method is tuned
on one set of trials and scored, with hard thresholds, detection and isolation, on a
second set the tuning never saw:

- uniform: one P(FA) at every node, the best of a log grid (8 per decade) on the
  training FOM (the thesis's approach, with the grid instead of a hand pick);
- tuned: per-node P(FA), optax Adam on the smooth surrogate FOM, started at uniform;
- analytic: per node, `optimal_pfa(dof, λ)` for the weakest fault the node sees (§3.3.2);
- coordinate: exact coordinate-wise search of the hard training FOM on per-node P(FA),
  started at uniform;
- ft: Fixed Threshold per node on the range, surrogate descent + exact coordinate polish;
- tuned_bounded / uniform_bounded: the same under "system P(FA) ≤ --bound".

Also P(MD) of three faults outside the mix (accel_y, thruster 2, gps_x alone), to show
what specialising the thresholds to the mix costs.

Writes tuning.json (top level: heldout_fom_uniform, heldout_fom_tuned, heldout_fom_ft
with 95 % intervals, heldout_system_pfa_tuned, tuning_seconds, and the rest) and
tuning.png to DIR (default results/).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from scs_jax import tuning
from scs_jax.apps.spacecraft import (
    Faults,
    SpacecraftParams,
    concat,
    group_bias,
    no_fault,
    scenarios,
    sensor_bias,
    thruster_stuck_off,
    thruster_stuck_on,
)
from scs_jax.apps.spacecraft.model import spacecraft_model
from scs_jax.consistency import ChiSquare, FixedThreshold
from scs_jax.studies.report import write_json

CHUNK = 8192
FULL = {"nominal": 40960, "per_mode": 8192, "steps": 200, "unmodeled": 8192}
# One chunk of 8192 trials per set (one compilation of each kernel).
QUICK = {"nominal": 4092, "per_mode": 820, "steps": 100, "unmodeled": 2048}
ISOLATE_QUICK = ("uniform", "tuned")  # what quick mode isolates (each test type compiles)


def fault_modes(params: SpacecraftParams) -> dict:
    """Name -> constructor `n -> Faults` of the five modes, magnitudes in sensor σ."""
    a, g = params.accel_sd, params.gps_sd
    return {
        "thruster_5 stuck off": lambda n: thruster_stuck_off(n, 5),
        "thruster_9 stuck on": lambda n: thruster_stuck_on(n, 9),
        "accel_x +4.5σ": lambda n: sensor_bias(n, "accel_x", 4.5 * a),
        "accel_z +4σ": lambda n: sensor_bias(n, "accel_z", 4.0 * a),
        "gps +3.5σ (x, y, z)": lambda n: group_bias(n, ("gps_x", "gps_y", "gps_z"), 3.5 * g),
    }


def unmodeled_modes(params: SpacecraftParams) -> dict:
    """Faults outside the training mix, to see what specialising to the mix costs."""
    a, g = params.accel_sd, params.gps_sd
    return {
        "accel_y +4.5σ": lambda n: sensor_bias(n, "accel_y", 4.5 * a),
        "thruster_2 stuck off": lambda n: thruster_stuck_off(n, 2),
        "gps_x alone +3.5σ": lambda n: sensor_bias(n, "gps_x", 3.5 * g),
    }


def fault_mix(params, n_nominal: int, per_mode: int, seed: int, modes: dict | None = None):
    """(Faults, mode [n]) of n_nominal nominal and per_mode trials of each mode, shuffled
    so that every chunk holds the same mix (one isolation bucket per method)."""
    modes = fault_modes(params) if modes is None else modes
    mode = np.concatenate(
        [np.full(n_nominal, -1)] + [np.full(per_mode, k) for k in range(len(modes))]
    )
    table = concat(no_fault(n_nominal), *(make(per_mode) for make in modes.values()))
    perm = np.random.default_rng(seed).permutation(mode.size)
    shuffled = Faults(
        table.stuck_off[perm],
        table.stuck_on[perm],
        table.sensor_bias[perm],
        table.commands[perm],
        sensor_names=table.sensor_names,
    )
    return shuffled, mode[perm]


def _machine() -> dict:
    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "load_average_1min": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
        "jax": jax.__version__,
        "device": str(jax.devices()[0]),
    }


def run(
    quick: bool,
    seed: int,
    nominal: int | None,
    per_mode: int | None,
    steps: int | None,
    bound: float,
    log=print,
) -> dict:
    sizes = dict(QUICK if quick else FULL)
    sizes.update(
        {
            k: v
            for k, v in (("nominal", nominal), ("per_mode", per_mode), ("steps", steps))
            if v is not None
        }
    )
    params = SpacecraftParams()
    model = spacecraft_model(params)
    names = list(fault_modes(params))
    weights = np.ones(len(names)) / len(names)
    t_start = time.perf_counter()

    def sets(mix_seed, key_seed):
        faults, mode = fault_mix(params, sizes["nominal"], sizes["per_mode"], mix_seed)
        sampler = scenarios.sampler(model, params, faults, dtype=jnp.float64)
        return sampler, mode, key_seed

    train = sets(seed, 1000 + seed)
    held = sets(seed + 1, 2000 + seed)
    t0 = time.perf_counter()
    stats = tuning.trial_stats(model, *train[:2], seed=train[2], chunk_size=CHUNK)
    ranges = tuning.trial_stats(
        model, *train[:2], seed=train[2], test=FixedThreshold(0.0), chunk_size=CHUNK
    )
    log(f"training statistics: {stats.n_trials} trials, {time.perf_counter() - t0:.1f} s")

    results: dict[str, dict] = {}
    seconds: dict[str, float] = {}

    t0 = time.perf_counter()
    sweep = tuning.uniform_sweep(stats, weights)
    seconds["uniform"] = time.perf_counter() - t0
    uniform = np.full(model.n_nodes, sweep.best_pfa)
    log(f"uniform: best P(FA) {sweep.best_pfa:.3g}, training FOM {sweep.fom[sweep.best_index]:.4f}")

    tuned = tuning.tune(stats, weights, init=sweep.best_pfa, steps=sizes["steps"])
    seconds["tuned"] = tuned.seconds
    log(f"tuned: training FOM {tuned.history['hard_fom'][-1]:.4f} in {tuned.seconds:.1f} s")

    t0 = time.perf_counter()
    analytic, lam = tuning.analytic_pfa(stats, len(names))
    seconds["analytic"] = time.perf_counter() - t0

    coord = tuning.coordinate_search(stats, weights, init=sweep.best_pfa)
    seconds["coordinate"] = coord.seconds

    ft = tuning.tune_ft(ranges, weights, steps=sizes["steps"])
    seconds["ft"] = ft.seconds
    ft_fom = float(tuning.rates(ft.theta, ranges, weights, param=tuning.LogThreshold()).fom)
    log(f"ft: training FOM {ft_fom:.4f} in {ft.seconds:.1f} s")

    bounded = tuning.tune(
        stats, weights, init=sweep.best_pfa, steps=sizes["steps"], max_system_pfa=bound, bound_z=2.0
    )
    seconds["tuned_bounded"] = bounded.seconds
    t0 = time.perf_counter()
    sweep_b = tuning.uniform_sweep(stats, weights, max_system_pfa=bound, bound_z=2.0)
    seconds["uniform_bounded"] = time.perf_counter() - t0

    tests = {
        "uniform": ChiSquare(uniform),
        "tuned": tuned.test,
        "analytic": ChiSquare(analytic),
        "coordinate": coord.test,
        "ft": ft.test,
        "tuned_bounded": bounded.test,
        "uniform_bounded": ChiSquare(np.full(model.n_nodes, sweep_b.best_pfa)),
    }
    per_node = {
        "uniform": uniform,
        "tuned": tuned.values,
        "analytic": analytic,
        "coordinate": coord.values,
        "ft": ft.values,
        "tuned_bounded": bounded.values,
        "uniform_bounded": np.full(model.n_nodes, sweep_b.best_pfa),
    }
    evals = {}
    for name, test in tests.items():
        t0 = time.perf_counter()
        isolate = not quick or name in ISOLATE_QUICK
        evals[name] = tuning.evaluate(
            model,
            *held[:2],
            test=test,
            weights=weights,
            seed=held[2],
            mode_names=names,
            isolate=isolate,
            chunk_size=CHUNK,
        )
        m = evals[name].metrics
        results[name] = {
            "heldout": m,
            "training_seconds": seconds[name],
            "per_node": {
                model.node_names[i]: float(per_node[name][i]) for i in np.flatnonzero(tuned.tested)
            },
        }
        log(
            f"  {name:16s} held-out FOM {m['fom'][0]:.4f} [{m['fom'][1]:.4f}, {m['fom'][2]:.4f}]"
            f"  P(FA) {m['pfa'][0]:.4f}  P(MD) {m['pmd'][0]:.4f}"
            + (f"  correct isolation {m['correct_isolation_all'][0]:.3f}" if isolate else "")
            + f"  ({time.perf_counter() - t0:.1f} s)"
        )
    gain = tuning.fom_difference(evals["tuned"], evals["uniform"], weights)
    gain_ft = tuning.fom_difference(evals["tuned"], evals["ft"], weights)
    fom_u, fom_t = results["uniform"]["heldout"]["fom"], results["tuned"]["heldout"]["fom"]
    beats = gain[1] > 0 and fom_t[1] > fom_u[2]
    verdict = (
        f"Tuned per-node P(FA) beats the best uniform P(FA) on held-out trials: FOM "
        f"{fom_t[0]:.4f} [{fom_t[1]:.4f}, {fom_t[2]:.4f}] vs {fom_u[0]:.4f} "
        f"[{fom_u[1]:.4f}, {fom_u[2]:.4f}]; the intervals do not overlap and the paired gain "
        f"is {gain[0]:.4f} [{gain[1]:.4f}, {gain[2]:.4f}]."
        if beats
        else f"Tuned per-node P(FA) does NOT beat the best uniform P(FA) by more than the "
        f"confidence interval on held-out trials: FOM {fom_t[0]:.4f} [{fom_t[1]:.4f}, "
        f"{fom_t[2]:.4f}] vs {fom_u[0]:.4f} [{fom_u[1]:.4f}, {fom_u[2]:.4f}], paired gain "
        f"{gain[0]:.4f} [{gain[1]:.4f}, {gain[2]:.4f}]."
    )
    pfa_b = results["tuned_bounded"]["heldout"]["pfa"]
    # ROC on the held-out statistics: the uniform family (one P(FA) swept) against the
    # tuned family (all tuned logits shifted together).
    held_stats = tuning.trial_stats(model, *held[:2], seed=held[2], chunk_size=CHUNK)
    grid = tuning.DEFAULT_GRID
    roc_u = tuning.uniform_sweep(held_stats, weights, grid=grid)
    shifts = np.linspace(-12, 6, 37)
    roc_t = [
        tuning.rates(np.where(tuned.tested, tuned.theta + s, tuned.theta), held_stats, weights)
        for s in shifts
    ]
    # Faults the tuning never modelled: detection only, fresh trials.
    extra = unmodeled_modes(params)
    n_x = sizes["unmodeled"]
    faults_x, mode_x = fault_mix(params, n_x, n_x, seed + 2, extra)
    sampler_x = scenarios.sampler(model, params, faults_x, dtype=jnp.float64)
    stats_x = tuning.trial_stats(model, sampler_x, mode_x, seed=3000 + seed, chunk_size=CHUNK)
    unmodeled = {}
    for name in ("uniform", "tuned", "uniform_bounded", "tuned_bounded"):
        theta = tuning.PfaLogits().init(np.clip(per_node[name], 1e-12, 0.5), model.n_nodes)
        r_x = tuning.rates(theta, stats_x, np.ones(len(extra)))
        unmodeled[name] = dict(zip(extra, np.asarray(r_x.pmd_modes).tolist(), strict=True))
    log(
        "unmodelled faults, P(MD): "
        + "; ".join(
            f"{n} " + ", ".join(f"{k} {v:.3f}" for k, v in unmodeled[n].items())
            for n in ("uniform", "tuned")
        )
    )
    report = {
        "heldout_fom_uniform": fom_u,
        "heldout_fom_tuned": fom_t,
        "heldout_fom_ft": results["ft"]["heldout"]["fom"],
        "heldout_system_pfa_tuned": results["tuned"]["heldout"]["pfa"],
        "tuning_seconds": seconds["tuned"],
        "tuning_seconds_by_method": seconds,
        "heldout_fom_gain_tuned_vs_uniform": gain,
        "heldout_fom_gain_tuned_vs_ft": gain_ft,
        "tuned_beats_uniform": bool(beats),
        "verdict": verdict,
        "bound": {
            "max_system_pfa": bound,
            "bound_z": 2.0,
            "heldout_system_pfa_tuned_bounded": pfa_b,
            "respected": bool(pfa_b[0] <= bound),
            "heldout_fom_tuned_bounded": results["tuned_bounded"]["heldout"]["fom"],
            "heldout_fom_uniform_bounded": results["uniform_bounded"]["heldout"]["fom"],
            "uniform_bounded_pfa": sweep_b.best_pfa,
        },
        "uniform_best_pfa": sweep.best_pfa,
        "methods": results,
        "analytic_lambda": {
            model.node_names[i]: float(lam[i]) for i in np.flatnonzero(tuned.tested)
        },
        "history": {
            k: tuned.history[k].tolist() for k in ("step", "tau", "fom", "hard_fom", "pfa", "pmd")
        },
        "uniform_sweep_training": {"grid": sweep.grid.tolist(), "fom": sweep.fom.tolist()},
        "roc_heldout": {
            "uniform": {
                "pfa": roc_u.pfa.tolist(),
                "pmd": roc_u.pmd.tolist(),
                "grid": grid.tolist(),
            },
            "tuned": {
                "pfa": [float(r.pfa) for r in roc_t],
                "pmd": [float(r.pmd) for r in roc_t],
                "logit_shift": shifts.tolist(),
            },
        },
        "unmodeled_pmd": {"trials_per_mode": n_x, "key_seed": 3000 + seed, **unmodeled},
        "setup": {
            "modes": names,
            "weights": weights.tolist(),
            "training": {
                "nominal": sizes["nominal"],
                "per_mode": sizes["per_mode"],
                "mix_seed": seed,
                "key_seed": train[2],
            },
            "heldout": {
                "nominal": sizes["nominal"],
                "per_mode": sizes["per_mode"],
                "mix_seed": seed + 1,
                "key_seed": held[2],
            },
            "steps": sizes["steps"],
            "optimizer": "optax.adam(0.1)",
            "tau": [0.5, 0.05],
            "quick": quick,
            "dtype": "float64",
        },
        "machine": _machine(),
        "total_seconds": time.perf_counter() - t_start,
    }
    log(verdict)
    return report


def plot(report: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(13, 9), layout="constrained")
    (a, b), (c, d) = fig.subplots(2, 2)
    names = list(report["methods"])
    foms = np.array([report["methods"][n]["heldout"]["fom"] for n in names])
    a.errorbar(
        range(len(names)),
        foms[:, 0],
        yerr=[foms[:, 0] - foms[:, 1], foms[:, 2] - foms[:, 0]],
        fmt="o",
        capsize=4,
    )
    a.set_xticks(range(len(names)), names, rotation=30, ha="right")
    a.set(ylabel="held-out FOM (95 % CI)", title="Held-out FOM by method")
    a.grid(alpha=0.3)
    h = report["history"]
    b.plot(h["step"], h["fom"], label="surrogate FOM (training)")
    b.plot(h["step"], h["hard_fom"], label="hard FOM (training)")
    b.axhline(report["heldout_fom_tuned"][0], color="k", ls=":", label="held-out FOM, tuned")
    b.axhline(report["heldout_fom_uniform"][0], color="C3", ls=":", label="held-out FOM, uniform")
    b.set(xlabel="Adam step", ylabel="FOM", title="Tuning curve", ylim=(0.6, 1.0))
    b.legend(fontsize=8)
    nodes = list(report["methods"]["tuned"]["per_node"])
    for n, style in (("uniform", "-"), ("tuned", "o"), ("analytic", "^")):
        vals = [report["methods"][n]["per_node"][x] for x in nodes]
        c.semilogy(range(len(nodes)), vals, style, label=n, alpha=0.8)
    c.set_xticks(range(len(nodes)), nodes, rotation=90, fontsize=7)
    c.set(ylabel="node P(FA)", title="Per-node P(FA)")
    c.legend(fontsize=8)
    r = report["roc_heldout"]
    for n, style in (("uniform", "C0-"), ("tuned", "C1-")):
        d.semilogx(r[n]["pfa"], 1 - np.asarray(r[n]["pmd"]), style, label=n)
    for n, mk in (("uniform", "C0o"), ("tuned", "C1o"), ("ft", "C2s"), ("analytic", "C4^")):
        m = report["methods"][n]["heldout"]
        d.plot(m["pfa"][0], 1 - m["pmd"][0], mk, ms=8, label=f"{n} (chosen)")
    d.set(
        xlabel="system P(FA), held-out",
        ylabel="1 − P(MD) (Eq. 3.4 weights)",
        title="Held-out ROC: uniform family vs tuned family (shifted logits)",
        xlim=(1e-4, 1),
        ylim=(0.4, 1.0),
    )
    d.legend(fontsize=8)
    d.grid(alpha=0.3, which="both")
    fig.savefig(path, dpi=110)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--quick",
        action="store_true",
        help=f"{QUICK['nominal']} nominal + {QUICK['per_mode']} per mode, {QUICK['steps']} steps",
    )
    parser.add_argument("--out", default="results", help="output folder (default results/)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--nominal", type=int, help="nominal trials per set")
    parser.add_argument("--per-mode", type=int, help="trials per fault mode per set")
    parser.add_argument("--steps", type=int, help="optimizer steps")
    parser.add_argument(
        "--bound",
        type=float,
        default=0.01,
        help="system P(FA) bound of the bounded run (default 0.01)",
    )
    args = parser.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    for name in ("nominal", "per_mode", "steps"):
        v = getattr(args, name)
        if v is not None and v < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1; got {v}")
    if not 0 < args.bound < 1:
        parser.error(f"--bound must lie in (0, 1); got {args.bound}")
    report = run(args.quick, args.seed, args.nominal, args.per_mode, args.steps, args.bound)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_json(report, out / "tuning.json", indent=1)
    try:
        plot(report, out / "tuning.png")
    except ImportError:
        print("matplotlib not installed: no plot")
    print(f"wrote {out / 'tuning.json'}; total {report['total_seconds']:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
