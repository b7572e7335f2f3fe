"""`diagnose` end to end on the spacecraft, for before/after comparisons across commits.

    .venv/bin/python benchmarks/end_to_end.py [TREE] [--trials N]

Imports `scs_jax` from TREE (a checkout of any commit; default: this one), so the same
script times two commits in fresh processes on the same machine: run it alternately on
both, twice each. 10⁴ faulty trials (the throughput benchmark's faults), float32,
persistent compilation cache off; for singles + groups and for all pairs: the first
call (compile + run), the best of 5 warm calls, and the sum of the suspects (equal
across commits when the decisions are). Prints one JSON line; the process's peak RSS
is included.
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
    ap.add_argument("--trials", type=int, default=10_000)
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

    n = args.trials
    p, r = _faulty_readings(n, jnp.float32)
    model = spacecraft_model(p)
    r32 = jnp.asarray(r)
    out: dict = {"tree": os.path.dirname(os.path.dirname(scs_jax.__file__)), "trials": n}
    with notices.quiet():
        for cands in ("singles", "pairs"):

            def call(c=cands):
                return diagnose(model, r32, pfa=0.003, candidates=c).suspects

            t0 = time.perf_counter()
            s = np.asarray(jax.block_until_ready(call()))
            first = time.perf_counter() - t0
            warm = []
            for _ in range(5):
                t0 = time.perf_counter()
                jax.block_until_ready(call())
                warm.append(time.perf_counter() - t0)
            out[cands] = {
                "first_call_s": first,
                "warm_s": min(warm),
                "diagnoses_per_s": n / min(warm),
                "suspects_sum": int(s.sum()),
            }
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
