"""The spacecraft over a maneuver: persistence windows, time to detect, drift.

B trajectories of T VHM steps (1 Hz; thrusters fired by `firing_schedule("cycle")`:
every thruster ON every other step), the integrators' r0, v0 carried from step to step
(`integrator_carry`, the thesis's HM_Update), diagnosis with isolation at every
detected step (`scs_jax.diagnose_series`, one-pass, float32). Sections:

- windows: per-step vs m-of-n rules on nominal trajectories (false alarms per step and
  alarm onsets per hour) and on faults starting at a random step in [20, 60): an
  accelerometer bias, a stuck-off thruster, an intermittent accelerometer bias, an
  accelerometer drift — time to detect and to isolate, P(MD) within 10 steps, correct
  isolation at the decision, with 95 % intervals (`scs_jax.persistence`);
- drift: position and velocity error of the carried state against the truth, with and
  without the carried variances and the periodic update from a navigation fix;
- speed: 10⁴ trajectories × 100 steps after compile (compile apart, for T = 10 and
  T = 100), against single-step `diagnose` of the same trial-steps in the same run.

Each finished section is written to DIR/time_series.json at once; a rerun skips the
sections already there (delete the file to start over).

    .venv/bin/python benchmarks/time_series.py [--quick] [--out results/time_series]
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path

import jax
import numpy as np

RULES = ("per-step", "2-of-3", "3-of-5", "3-consecutive")
PFA = 1e-3  # per node
DEADLINE = 10  # steps, for P(MD) within a deadline
ONSETS = (20, 60)


def _setup():
    from scs_jax.apps.spacecraft import SpacecraftParams
    from scs_jax.apps.spacecraft.model import spacecraft_model

    p = SpacecraftParams()
    return p, spacecraft_model(p)


def _faults(kind: str, n: int, seed: int):
    from scs_jax.apps.spacecraft import maneuver as mv

    sd = 0.00212  # accelerometer σ (MIMU)
    make = {
        "nominal": lambda: mv.no_fault(n),
        "accel_bias_4sd": lambda: mv.bias(n, "accel_x", 4 * sd, ONSETS, seed=seed),
        "thruster_5_stuck_off": lambda: mv.stuck_off(n, 5, ONSETS, seed=seed),
        "accel_intermittent_6sd": lambda: mv.intermittent(
            n, "accel_x", 6 * sd, ONSETS, on_steps=2, off_steps=4, seed=seed
        ),
        "accel_drift": lambda: mv.drift(n, "accel_x", 0.2 * sd, ONSETS, seed=seed),
    }
    return make[kind]()


def _simulate(p, model, faults, steps: int, seed: int):
    from scs_jax.apps.spacecraft import maneuver as mv
    from scs_jax.apps.spacecraft.model import reading_columns

    sim = mv.simulate_maneuver(p, jax.random.key(seed), faults, mv.firing_schedule(steps))
    z = np.asarray(sim.readings)[..., reading_columns(model, p)]
    return sim, z


def _truth(faults, names) -> np.ndarray:
    truth = np.zeros((faults.n_trials, len(names)), bool)
    for i in range(faults.n_trials):
        obj = faults.faulty_object(i)
        if obj is not None:
            truth[i, names.index(obj)] = True
    return truth


def windows(p, model, n: int, steps: int) -> dict:
    from scs_jax import diagnose_series
    from scs_jax import persistence as ps
    from scs_jax.apps.spacecraft.series import integrator_carry

    carry = integrator_carry(model, p)
    out = {"pfa_per_node": PFA, "trajectories": n, "steps": steps, "deadline": DEADLINE}
    for k, kind in enumerate(
        (
            "nominal",
            "accel_bias_4sd",
            "thruster_5_stuck_off",
            "accel_intermittent_6sd",
            "accel_drift",
        )
    ):
        faults = _faults(kind, n, seed=k)
        sim, z = _simulate(p, model, faults, steps, seed=100 + k)
        res = diagnose_series(model, z, carry=carry, pfa=PFA)
        onset = np.asarray(sim.onset)
        free = ps.nominal_steps(onset, steps)
        truth = _truth(faults, list(res.candidate_names))
        faulty = onset >= 0
        rows = {}
        for rule in RULES:
            v = res.window(rule)
            row = {"false_alarm": ps.false_alarm_rate(v.alarm, free, dt_s=float(p.dt_vhm))}
            if faulty.any():
                row |= {
                    "time_to_detect": ps.time_to(v.first_detection, onset),
                    "time_to_isolate": ps.time_to(v.first_isolation, onset),
                    "missed_within_deadline": ps.missed_within(v.alarm, onset, DEADLINE),
                    "isolation_at_decision": ps.correct_isolation(v.suspects, truth, faulty),
                    "isolation_at_end": ps.correct_isolation(v.final_suspects, truth, faulty),
                }
            rows[rule] = row
        out[kind] = rows
        print(f"  windows: {kind} done", file=sys.stderr)
    nominal = out["nominal"]
    out["false_alarm_rate_per_step"] = nominal["per-step"]["false_alarm"]["rate_per_step"]
    out["false_alarm_rate_windowed"] = {
        r: nominal[r]["false_alarm"]["rate_per_step"] for r in RULES if r != "per-step"
    }
    return out


def drift(p, model, n: int, steps: int) -> dict:
    """Carried-state error against the truth, nominal trajectories, four update rules."""
    from scs_jax import diagnose_series
    from scs_jax.apps.spacecraft.series import integrator_carry

    faults = _faults("nominal", n, seed=0)
    sim, z = _simulate(p, model, faults, steps, seed=7)
    pos, vel = np.asarray(sim.position), np.asarray(sim.velocity)
    prev_r = np.concatenate([np.broadcast_to(p.r0, (n, 1, 3)), pos[:, :-1]], axis=1)
    prev_v = np.concatenate([np.broadcast_to(p.v0, (n, 1, 3)), vel[:, :-1]], axis=1)
    out = {"trajectories": n, "steps": steps, "fix_sd": [0.1, 0.001], "configs": {}}
    for variance in (True, False):
        for fix in (None, 10):
            carry = integrator_carry(model, p, variance=variance, fix_every=fix)
            res = diagnose_series(model, z, carry=carry, inputs=np.asarray(sim.fix), pfa=PFA)
            r_err = np.sqrt(((res.state["r"] - prev_r) ** 2).mean(axis=(0, 2)))
            v_err = np.sqrt(((res.state["v"] - prev_v) ** 2).mean(axis=(0, 2)))
            r_sd = np.sqrt(res.state["r_var"].mean(axis=(0, 2)))
            fa = res.detected.mean(axis=0)
            name = f"variance={variance}, fix_every={fix}"
            out["configs"][name] = {
                "position_rms_m": r_err.tolist(),
                "velocity_rms_m_s": v_err.tolist(),
                "position_sd_claimed_m": r_sd.tolist(),
                "false_alarm_per_step": fa.tolist(),
                "false_alarm_first_10": float(fa[:10].mean()),
                "false_alarm_last_10": float(fa[-10:].mean()),
            }
            print(f"  drift: {name} done", file=sys.stderr)
    return out


def _best(fn, repeat: int) -> float:
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def speed(p, model, n: int, steps: int, repeat: int) -> dict:
    import jax.numpy as jnp

    from scs_jax import diagnose, diagnose_series
    from scs_jax.apps.spacecraft import maneuver as mv
    from scs_jax.apps.spacecraft.series import integrator_carry

    quarter = n // 4
    faults = mv.concat(
        mv.no_fault(n - 2 * quarter),
        mv.bias(quarter, "accel_x", 4 * 0.00212, ONSETS, seed=1),
        mv.stuck_off(quarter, 5, ONSETS, seed=2),
    )
    sim, z = _simulate(p, model, faults, steps, seed=11)
    z = z.astype(np.float32)
    carry = integrator_carry(model, p)
    out = {"trajectories": n, "steps": steps, "dtype": "float32", "pfa_per_node": PFA}

    def first(fn):
        t0 = time.perf_counter()
        fn()
        return time.perf_counter() - t0

    # Detection scans compile per trajectory length: first calls for T = 10 and T = 100.
    for t in (10, steps):
        sub = z[:, :t]
        once = first(
            lambda sub=sub: diagnose_series(model, sub, carry=carry, pfa=PFA, isolate=False)
        )
        warm = _best(
            lambda sub=sub: diagnose_series(model, sub, carry=carry, pfa=PFA, isolate=False), 1
        )
        out[f"detect_compile_s_T{t}"] = once - warm
    once = first(lambda: diagnose_series(model, z, carry=carry, pfa=PFA))
    res = diagnose_series(model, z, carry=carry, pfa=PFA)
    run = _best(lambda: diagnose_series(model, z, carry=carry, pfa=PFA), repeat)
    out["first_call_s"] = once
    out["compile_s"] = once - run
    out["run_s"] = run
    out["steps_per_s"] = n * steps / run
    out["detected_share"] = float(res.detected.mean())
    out["isolated_steps"] = int(res.detected.sum())
    # The same trial-steps as one flat batch of single-step diagnoses, params from the
    # carried state of each step.
    flat_z = jnp.asarray(z.reshape(n * steps, -1))
    state = jax.tree.map(lambda a: a.reshape(n * steps, *a.shape[2:]), res.state)
    params = jax.tree.map(np.asarray, jax.jit(carry.params)(state))
    one = diagnose(model, flat_z, pfa=PFA, params=params)
    same = np.array_equal(np.asarray(one.suspects).reshape(res.suspects.shape), res.suspects)
    single = _best(
        lambda: np.asarray(diagnose(model, flat_z, pfa=PFA, params=params).suspects), repeat
    )
    out["single_step_diagnose_s"] = single
    out["single_step_per_s"] = n * steps / single
    out["series_vs_single_step"] = single / run
    out["suspects_equal_single_step"] = bool(same)
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return out


def _plot(res: dict, path: Path) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    w = res.get("windows")
    if w:
        ax = axes[0]
        kinds = ["accel_bias_4sd", "thruster_5_stuck_off", "accel_intermittent_6sd", "accel_drift"]
        for kind, marker in zip(kinds, "osv^", strict=True):
            xs, ys = [], []
            for rule in RULES:
                xs.append(w["nominal"][rule]["false_alarm"]["onsets_per_hour"])
                ys.append(w[kind][rule]["time_to_detect"]["median"])
            ax.plot(xs, ys, marker=marker, label=kind)
            for x, y, rule in zip(xs, ys, RULES, strict=True):
                ax.annotate(rule, (x, y), fontsize=7)
        ax.set_xscale("symlog", linthresh=0.1)
        ax.set_xlabel("false-alarm onsets per hour (nominal; symlog)")
        ax.set_ylabel("median time to detect (steps)")
        ax.set_title(f"Persistence trade-off (P(FA) {PFA:g} per node)")
        ax.legend(fontsize=7)
        ax = axes[1]
        for kind in kinds:
            ax.plot(
                RULES,
                [w[kind][r]["isolation_at_decision"]["correct"] for r in RULES],
                marker="o",
                label=kind,
            )
        ax.set_ylabel("correct isolation at the decision")
        ax.set_title("Isolation by rule")
        ax.legend(fontsize=7)
    d = res.get("drift")
    if d:
        ax = axes[2]
        for name, c in d["configs"].items():
            ax.semilogy(c["position_rms_m"], label=name)
        ax.set_xlabel("step")
        ax.set_ylabel("carried r0 error, RMS (m)")
        ax.set_title("Integration drift (nominal)")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv=None) -> int:
    from scs_jax.studies.report import write_json

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer trajectories (a few minutes)")
    ap.add_argument("--out", default="results/time_series")
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_compilation_cache", False)  # honest compile times
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "time_series.json"
    res = json.loads(path.read_text()) if path.exists() else {}
    res["quick"] = args.quick
    res["device"] = str(jax.devices()[0])
    p, model = _setup()
    n_study = 2000 if args.quick else 10000
    sections = {
        "speed": lambda: speed(p, model, 10000, 100, repeat=2 if args.quick else 3),
        "windows": lambda: windows(p, model, n_study, 100),
        "drift": lambda: drift(p, model, n_study // 2, 300 if args.quick else 600),
    }
    for name, run in sections.items():
        if name in res:
            print(f"{name}: already in {path}, skipped", file=sys.stderr)
            continue
        t0 = time.perf_counter()
        res[name] = run()
        res[name]["section_s"] = time.perf_counter() - t0
        write_json(res, path, indent=1)
        print(f"{name}: done in {res[name]['section_s']:.0f} s", file=sys.stderr)
    res["steps_per_s"] = res["speed"]["steps_per_s"]
    res["false_alarm_rate_per_step"] = res["windows"]["false_alarm_rate_per_step"]
    res["false_alarm_rate_windowed"] = res["windows"]["false_alarm_rate_windowed"]
    write_json(res, path, indent=1)
    _plot(res, out / "time_series.png")
    s = res["speed"]
    print(
        json.dumps(
            {
                "steps_per_s": round(s["steps_per_s"]),
                "run_s": round(s["run_s"], 2),
                "compile_s": round(s["compile_s"], 1),
                "series_vs_single_step": round(s["series_vs_single_step"], 2),
                "false_alarm_rate_per_step": res["false_alarm_rate_per_step"],
                "false_alarm_rate_windowed": res["false_alarm_rate_windowed"],
            },
            indent=1,
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
