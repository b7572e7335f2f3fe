"""The global mode's first call (compile + run) and warm call, for before/after comparisons
across commits.

    .venv/bin/python benchmarks/global_first_call.py [TREE] [--chains 100,300]

Imports `scs_jax` from TREE (a checkout of any commit; default: this one), so the same
script times two commits in fresh processes: run it alternately on both. Float32,
persistent compilation cache off. Points: the spacecraft (10⁴ faulty trials, the
shared factorization), the spacecraft on the per-trial solver (256 trials), and chains
of n sensed gains (every node sensed, 1,024 trials). Each: first call, best of 3 warm
calls, the sum of the suspects (equal across commits when the decisions are). Prints
one JSON line with the process's peak RSS.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    ap.add_argument("tree", nargs="?", default=here, help="checkout to import scs_jax from")
    ap.add_argument("--chains", default="100,300", help="chain lengths (gains), comma-separated")
    args = ap.parse_args(argv)
    os.environ["SCS_JAX_CACHE"] = "0"
    sys.path.insert(0, os.path.join(args.tree, "benchmarks"))
    sys.path.insert(0, args.tree)
    import jax
    import jax.numpy as jnp
    import numpy as np

    jax.config.update("jax_enable_compilation_cache", False)
    from throughput import _faulty_readings

    import scs_jax
    from scs_jax import diagnose, notices
    from scs_jax.apps.spacecraft.model import spacecraft_model
    from scs_jax.model import Gain, Model, Sensor
    from scs_jax.modes import GlobalParity

    def timed(model, readings, mode, pfa):
        def call():
            return np.asarray(diagnose(model, readings, pfa=pfa, mode=mode).suspects)

        t0 = time.perf_counter()
        s = call()
        first = time.perf_counter() - t0
        warm = []
        for _ in range(3):
            t0 = time.perf_counter()
            call()
            warm.append(time.perf_counter() - t0)
        return {"first_call_s": first, "warm_s": min(warm), "suspects_sum": int(s.sum())}

    out: dict = {"tree": os.path.dirname(os.path.dirname(scs_jax.__file__))}
    p, r = _faulty_readings(10_000, jnp.float32)
    model = spacecraft_model(p)
    r = jnp.asarray(r)
    with notices.quiet():
        out["spacecraft"] = timed(model, r, GlobalParity(), 0.003)
        out["spacecraft_per_trial"] = timed(model, r[:256], GlobalParity(solver="per_trial"), 0.003)
        rng = np.random.default_rng(0)
        for n in (int(c) for c in args.chains.split(",") if c):
            k = 1.0 + 0.05 * (-1.0) ** np.arange(1, n + 1)  # gains whose product stays ~1
            gains = [Gain(f"g{i}", f"x{i - 1}", f"x{i}", float(k[i - 1])) for i in range(1, n + 1)]
            chain = Model(gains, [Sensor(f"s{i}", f"x{i}", 0.1) for i in range(n + 1)]).build()
            truth = np.cumprod(np.r_[1.0, k])
            z = truth + 0.1 * rng.standard_normal((1024, n + 1))
            z[::4, n // 2] += 3.0  # a bias on a quarter of the trials
            out[f"chain_{n}"] = timed(chain, jnp.asarray(z, jnp.float32), "global", 0.01)
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
