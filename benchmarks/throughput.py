"""Throughput of the vectorized engine against the per-trial reference (issue 6).

One diagnosis = detection plus every single suspension and group on the spacecraft
model. Faulty trials (x-accelerometer bias, thruster 5 stuck off, GPS group bias, a
command read-back bias, all detected) so every trial is isolated. Compile time is
reported apart from run time; run time is the best of `--repeat` calls. The reference
runs on the first `--ref-trials` trials of the same inputs, in the same process.

    .venv/bin/python benchmarks/throughput.py [--quick] [--out results/throughput.json]

Prints JSON; the top level holds the headline configuration (float32, batch 10⁴ faulty
trials, singles + groups).
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import sys
import time
from pathlib import Path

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


def _time(fn, repeat: int) -> tuple[float, float]:
    t0 = time.perf_counter()
    jax.block_until_ready(fn())
    first = time.perf_counter() - t0
    runs = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        runs.append(time.perf_counter() - t0)
    best = min(runs)
    return max(first - best, 0.0), best


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes for CI")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--ref-trials", type=int, default=None)
    ap.add_argument("--out", default=None, help="write the JSON here too")
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    from scs_jax import diagnose, reference
    from scs_jax.apps.spacecraft.model import spacecraft_model
    from scs_jax.jaxconfig import configure

    configure()
    head = 1000 if args.quick else 10_000
    batches = [1, 100, 1000] if args.quick else [1, 100, 1000, 10_000, 100_000]
    ref_trials = args.ref_trials or (5 if args.quick else 20)
    pfa = 0.003
    results = {"runs": []}
    model = None
    for dtype in (jnp.float32, jnp.float64):
        p, readings = _faulty_readings(max(batches), dtype)
        model = spacecraft_model(p)
        for batch in batches:
            r = jnp.asarray(readings[:batch])
            for method in ("planned", "vmap"):
                if method == "vmap" and batch > 10_000:
                    continue  # minutes; the scaling is clear by then
                compile_s, run_s = _time(
                    lambda r=r, m=method, mod=model: diagnose(mod, r, pfa=pfa, method=m).suspects,
                    args.repeat if batch <= 10_000 else 1,
                )
                results["runs"].append(
                    {
                        "dtype": jnp.dtype(dtype).name,
                        "batch": batch,
                        "method": method,
                        "compile_s": compile_s,
                        "run_s": run_s,
                        "diagnoses_per_s": batch / run_s,
                    }
                )
                print(json.dumps(results["runs"][-1]), file=sys.stderr)
    # Headline: float32, `head` faulty trials, singles + groups.
    _, readings = _faulty_readings(head, jnp.float32)
    r32 = jnp.asarray(readings)
    compile_s, run_s = _time(lambda: diagnose(model, r32, pfa=pfa).suspects, args.repeat)
    jax_rate = head / run_s
    d = diagnose(model, r32, pfa=pfa)
    t0 = time.perf_counter()
    ref = reference.diagnose(model, np.asarray(readings[:ref_trials], dtype=float), pfa=pfa)
    ref_rate = ref_trials / (time.perf_counter() - t0)
    agree = bool(np.array_equal(np.asarray(d.suspects[:ref_trials]), ref.suspects))
    pair_n = 200 if args.quick else 2000
    rp = jnp.asarray(readings[:pair_n])
    pair_compile, pair_run = _time(
        lambda: diagnose(model, rp, pfa=pfa, candidates="pairs").suspects, 1
    )
    n_pairs = len(diagnose(model, rp[:1], pfa=pfa, candidates="pairs").candidate_names)
    out = {
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor(),
            "cpus": jax.local_device_count(),
            "device": str(jax.devices()[0]),
            "jax": jax.__version__,
        },
        "headline": {
            "dtype": "float32",
            "batch": head,
            "candidates": "singles+groups",
            "n_candidates": len(d.candidate_names),
            "detected": float(np.mean(d.detected)),
        },
        "jax_diagnoses_per_s": jax_rate,
        "reference_diagnoses_per_s": ref_rate,
        "speedup": jax_rate / ref_rate,
        "reference_trials": ref_trials,
        "reference_agrees": agree,
        "pairs_diagnoses_per_s": pair_n / pair_run,
        "pairs_candidates": n_pairs,
        "pairs_compile_s": pair_compile,
        "compile_s": compile_s,
        "peak_rss_mb": _peak_rss_mb(),
        **results,
    }
    text = json.dumps(out, indent=1)
    print(text)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text)
    return out


if __name__ == "__main__":
    main()
