"""Throughput of the vectorized engine against the per-trial reference.

One diagnosis = detection plus every single suspension and group on the spacecraft
model (46 candidates), or plus every pair of objects as well (1036). The trials are
faulty (x-accelerometer bias, thruster 5 stuck off, GPS group bias, a command read-back
bias) and all detected, so every trial is isolated. Compile time (first call minus the
best later call; the persistent compilation cache is off) is reported apart from run
time (the best of `--repeat` calls). The reference runs on the first `--ref-trials`
trials of the same inputs, in the same process.

    .venv/bin/python benchmarks/throughput.py [--quick] [--out results/throughput.json]

Prints JSON; the top level holds the headline configuration (float32, batch 10⁴ faulty
trials, singles + groups). `changes` holds each speed change measured before and
after in this same run.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np


def _faulty_readings(n: int, dtype):
    from scs_jax.apps.spacecraft import faults as F
    from scs_jax.apps.spacecraft.params import MIMU_ACCEL_SD, SpacecraftParams
    from scs_jax.apps.spacecraft.simulator import simulate

    p = SpacecraftParams()
    q = -(-n // 4)
    faults = F.concat(
        F.sensor_bias(q, "accel_x", 12 * MIMU_ACCEL_SD),
        F.thruster_stuck_off(q, 5),
        F.group_bias(q, ("gps_x", "gps_y", "gps_z"), 15.0),
        F.sensor_bias(q, "cmd_3", 0.5),
    )
    sim = simulate(p, jax.random.PRNGKey(0), faults.n_trials, faults, dtype=dtype)
    return p, np.asarray(sim.readings)[:n]


def _modes(n: int, pfa: float, repeat: int) -> dict:
    """One-pass vs global mode, same faulty trials, float32, singles + groups, `diagnose`
    end to end, in this run; compile = first call minus the best later call (the
    persistent cache is off). The global mode's suspects are compared with the plain
    NumPy reference (`scs_jax.reference.global_`) on a few float64 trials."""
    from scs_jax import GlobalParity, diagnose
    from scs_jax.apps.spacecraft.model import spacecraft_model
    from scs_jax.reference import global_ as reference_global

    p, readings = _faulty_readings(n, jnp.float32)
    model = spacecraft_model(p)
    r32 = jnp.asarray(readings)
    out = {"batch": n, "dtype": "float32", "candidates": "singles+groups"}
    for mode in ("one_pass", "global"):
        compile_s, run_s = _time(
            lambda m=mode: diagnose(model, r32, pfa=pfa, mode=m).suspects, repeat
        )
        d = diagnose(model, r32, pfa=pfa, mode=mode)
        out[mode] = {
            "compile_s": compile_s,
            "run_s": run_s,
            "diagnoses_per_s": n / run_s,
            "detected": float(np.mean(d.detected)),
            "mean_suspects": float(np.asarray(d.suspects).sum(1)[np.asarray(d.detected)].mean()),
        }
    # The two ways of evaluating every suspension, on the same 256 trials: the deletion
    # formula on one shared factorization (kept: "auto"), and masks as row weights on
    # each trial's own factorization ("per_trial", the general path).
    sub = r32[:256]
    for solver in ("auto", "per_trial"):
        mode = GlobalParity(solver=solver)
        c, t = _time(lambda m=mode: diagnose(model, sub, pfa=pfa, mode=m).suspects, repeat)
        out[f"global_{solver}_256"] = {"compile_s": c, "run_s": t, "diagnoses_per_s": 256 / t}
    out["downdate_vs_row_weights_speed"] = (
        out["global_auto_256"]["diagnoses_per_s"] / out["global_per_trial_256"]["diagnoses_per_s"]
    )
    few = np.asarray(readings[:: max(1, n // 4)][:4], dtype=float)
    d64 = diagnose(model, jnp.asarray(few, jnp.float64), pfa=pfa, mode="global")
    ref = reference_global.diagnose(model, few, pfa=pfa)
    out["global"]["reference_agrees_float64"] = bool(
        np.array_equal(np.asarray(d64.suspects), ref.suspects)
    )
    out["global_vs_one_pass_speed"] = (
        out["global"]["diagnoses_per_s"] / out["one_pass"]["diagnoses_per_s"]
    )
    return out


def _time(fn, repeat: int) -> tuple[float, float]:
    """(compile_s, run_s): `scs_jax.timing.time_call`."""
    from scs_jax.timing import time_call

    return time_call(fn, repeat)


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _machine() -> dict:
    return {
        "platform": platform.platform(),
        "processor": platform.processor(),
        "cpu_count": os.cpu_count(),
        "device": str(jax.devices()[0]),
        "device_kind": jax.devices()[0].device_kind,
        "jax": jax.__version__,
    }


def _change(name, before_label, before, after_label, after, n, n_before=None):
    """One before/after pair measured in this run: rates in diagnoses (or trials) per s.

    `n_before`: trials of the "before" call when it ran fewer (rates are per trial)."""
    n_before = n if n_before is None else n_before
    return {
        "change": name,
        "before": before_label,
        "after": after_label,
        "trials": n,
        "before_per_s": n_before / before[1],
        "after_per_s": n / after[1],
        "ratio": (n / after[1]) / (n_before / before[1]),
        "before_compile_s": before[0],
        "after_compile_s": after[0],
    }


def _changes(args, head: int, pfa: float, log) -> list:
    """Each speed change, before and after, in this (child) process, on the same trials."""
    from scs_jax import diagnose
    from scs_jax.apps.spacecraft.model import spacecraft_model

    p, readings = _faulty_readings(head, jnp.float32)
    model = spacecraft_model(p)
    r32 = jnp.asarray(readings)
    # Each speed change, before and after, in this run, on the same trials, through
    # the public API: `diagnose(method=...)` selects the earlier kernels. (The first engine's
    # "detection layout" and "re-packing" rows timed kernels that are private or gone;
    # their last numbers are in docs/results_throughput.md.)
    changes = []
    n_block = 1024 if args.quick else 4096
    block = r32[:n_block]

    def method_time(candidates, method, x, repeat):
        chunk = 256 if method == "vmap" else None
        return _time(
            lambda: (
                diagnose(
                    model, x, pfa=pfa, candidates=candidates, method=method, chunk=chunk
                ).suspects
            ),
            repeat,
        )

    for cands, name in (
        ("singles", "recompute only what changes"),
        ("pairs", "pairs composed from singles"),
    ):
        # The vmap kernel runs 256 trials (seconds a call); rates are per trial.
        vm = method_time(cands, "vmap", block[:256], 1)
        pl = method_time(cands, "unrolled", block, args.repeat)
        changes.append(_change(name, "vmap", vm, "planned (unrolled)", pl, n_block, 256))
    # Scale work: the same diagnose() end to end, unrolled kernels (before) vs family
    # kernels (after, the default), first call (compile + run) and warm rate.
    for cands in ("singles", "pairs"):
        timed = {}
        for method in ("unrolled", "planned"):
            jax.clear_caches()  # each compiles from scratch (no persistent cache either)
            timed[method] = _time(
                lambda c=cands, m=method: (
                    diagnose(model, r32, pfa=pfa, candidates=c, method=m).suspects
                ),
                args.repeat,
            )
        changes.append(
            _change(
                f"relation families, planned isolation as data ({cands}, diagnose end to end)",
                "unrolled",
                timed["unrolled"],
                "families",
                timed["planned"],
                head,
            )
        )
    # Scale work, fifth pass: blocks of trials dispatched from one thread per CPU core
    # (`scs_jax.runtime.THREADS`: None) vs from this thread alone (1). Warm calls,
    # alternated, best of 2 * repeat each.
    from scs_jax import runtime

    for cands in ("singles", "pairs"):
        best = {1: np.inf, None: np.inf}
        jax.block_until_ready(diagnose(model, r32, pfa=pfa, candidates=cands).suspects)
        try:
            for _ in range(2 * args.repeat):
                for threads in best:
                    runtime.THREADS = threads
                    t0 = time.perf_counter()
                    jax.block_until_ready(diagnose(model, r32, pfa=pfa, candidates=cands).suspects)
                    best[threads] = min(best[threads], time.perf_counter() - t0)
        finally:
            runtime.THREADS = None
        changes.append(
            _change(
                f"blocks dispatched from {runtime.threads()} threads ({cands}, warm)",
                "one thread",
                (None, best[1]),
                "one per core",
                (None, best[None]),
                head,
            )
        )
    for c in changes:
        log(c)
    return changes


def main(argv=None) -> dict:
    from scs_jax.studies.report import write_json

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes for CI")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--ref-trials", type=int, default=None)
    ap.add_argument("--out", default=None, help="write the JSON here too")
    ap.add_argument(
        "--modes-only", action="store_true", help="only the mode axis (one-pass vs global)"
    )
    ap.add_argument("--changes-only", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    jax.config.update("jax_enable_compilation_cache", False)  # honest compile times
    from scs_jax import diagnose
    from scs_jax.apps.spacecraft.model import spacecraft_model
    from scs_jax.reference import one_pass as reference

    def log(rec):
        print(json.dumps(rec), file=sys.stderr, flush=True)
        return rec

    head = 1000 if args.quick else 10_000
    if args.changes_only:
        out = {"changes": _changes(args, head, 0.003, log), "peak_rss_mb": _peak_rss_mb()}
        print(json.dumps(out))
        return out
    modes = log({"modes": _modes(head, pfa=0.003, repeat=args.repeat)})["modes"]
    if args.modes_only:
        out = {"machine": _machine(), "modes": modes, "peak_rss_mb": _peak_rss_mb()}
        print(json.dumps(out, indent=1))
        if args.out:
            write_json(out, args.out, indent=1)
        return out
    batches = [1, 100, 1000] if args.quick else [1, 100, 1000, 10_000, 100_000]
    ref_trials = args.ref_trials or (5 if args.quick else 20)
    pfa = 0.003
    runs = []
    for dtype in (jnp.float32, jnp.float64):
        p, readings = _faulty_readings(max(batches), dtype)
        model = spacecraft_model(p)
        for batch in batches:
            r = jnp.asarray(readings[:batch])
            for method in ("planned", "vmap"):
                if method == "vmap" and batch > 10_000:
                    continue  # ~20 s a call; the scaling is clear by then
                compile_s, run_s = _time(
                    lambda r=r, m=method, mod=model: diagnose(mod, r, pfa=pfa, method=m).suspects,
                    args.repeat if batch <= 10_000 else 1,
                )
                runs.append(
                    log(
                        {
                            "dtype": jnp.dtype(dtype).name,
                            "batch": batch,
                            "method": method,
                            "compile_s": compile_s,
                            "run_s": run_s,
                            "diagnoses_per_s": batch / run_s,
                        }
                    )
                )

    # Headline: float32, `head` faulty trials, singles + groups, diagnose() as a user
    # calls it (method "auto" picks the planned kernel at this size).
    p, readings = _faulty_readings(head, jnp.float32)
    model = spacecraft_model(p)
    r32 = jnp.asarray(readings)
    compile_s, run_s = _time(lambda: diagnose(model, r32, pfa=pfa).suspects, args.repeat)
    jax_rate = head / run_s
    d = diagnose(model, r32, pfa=pfa)
    t0 = time.perf_counter()
    ref = reference.diagnose(model, np.asarray(readings[:ref_trials], dtype=float), pfa=pfa)
    ref_rate = ref_trials / (time.perf_counter() - t0)
    d64 = diagnose(model, jnp.asarray(readings[:ref_trials], dtype=jnp.float64), pfa=pfa)
    agree = bool(np.array_equal(np.asarray(d64.suspects), ref.suspects))
    agree32 = float(np.mean(np.asarray(d.suspects[:ref_trials]) == ref.suspects))

    # Pairs (simultaneous faults): singles + every pair of objects.
    pairs = diagnose(model, r32[:1], pfa=pfa, candidates="pairs").candidate_names
    pair_compile, pair_run = _time(
        lambda: diagnose(model, r32, pfa=pfa, candidates="pairs", method="planned").suspects,
        args.repeat,
    )

    # The earlier kernels' rows in a child process: the unrolled kernels' compiles
    # (~3 GB for pairs) would otherwise set this process's peak memory.
    child = subprocess.run(
        [sys.executable, __file__, "--changes-only", "--repeat", str(args.repeat)]
        + (["--quick"] if args.quick else []),
        capture_output=True,
        text=True,
        check=True,
    )
    earlier = json.loads(child.stdout.strip().splitlines()[-1])
    changes = earlier["changes"]
    # Compile once: a rebuilt model and a new batch size reuse the compiled kernels.
    jax.block_until_ready(diagnose(model, r32, pfa=pfa).suspects)
    t0 = time.perf_counter()
    jax.block_until_ready(diagnose(spacecraft_model(p), r32, pfa=pfa).suspects)
    rebuilt_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    jax.block_until_ready(diagnose(model, r32[: head - 1234], pfa=pfa).suspects)
    new_batch_s = time.perf_counter() - t0
    compile_once = {"rebuilt_model_first_call_s": rebuilt_s, "new_batch_size_call_s": new_batch_s}
    log(compile_once)

    out = {
        "machine": _machine(),
        "command": "benchmarks/throughput.py" + (" --quick" if args.quick else ""),
        "headline": {
            "dtype": "float32",
            "batch": head,
            "candidates": "singles+groups",
            "n_candidates": len(d.candidate_names),
            "detected": float(np.mean(d.detected)),
            "method": "auto (planned: family kernels)",
        },
        "jax_diagnoses_per_s": jax_rate,
        "reference_diagnoses_per_s": ref_rate,
        "speedup": jax_rate / ref_rate,
        "reference_trials": ref_trials,
        "reference_agrees_float64": agree,
        "float32_agreement_with_reference": agree32,
        "pairs_diagnoses_per_s": head / pair_run,
        "pairs_candidates": len(pairs),
        "pairs_compile_s": pair_compile,
        "compile_s": compile_s,
        "peak_rss_mb": _peak_rss_mb(),
        "earlier_kernels_peak_rss_mb": earlier["peak_rss_mb"],
        "modes": modes,
        "compile_once": compile_once,
        "changes": changes,
        "runs": runs,
    }
    text = json.dumps(out, indent=1)
    print(text)
    if args.out:
        write_json(out, args.out, indent=1)
    return out


if __name__ == "__main__":
    main()
