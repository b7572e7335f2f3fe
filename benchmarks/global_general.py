"""The global mode with missing readings: 0 %, 10 % and 50 % of trials missing one, in one run.

    .venv/bin/python benchmarks/global_general.py [--trials 2048] [--grid [N ...]] [--out FILE]

The spacecraft in the global mode, `--trials` faulty float32 trials (as
benchmarks/throughput.py makes them: accelerometer bias, thruster stuck off, GPS group
bias, command bias), every single suspension and group, with 0 %, 10 % and 50 % of the
trials missing one reading (NaN, at a random sensor). A missing reading's row is
removed in the kernel by the deletion formula from its group's factorization; trials
whose variances no other trial shares factor in the kernel. `deletion=False` re-solves
every suspension of a trial that takes the general path instead, for comparison in
the same run. Each case runs in a fresh process with the persistent
compilation cache off: first call (compile included) and the best of `--repeat` warm
calls, diagnoses per second, peak RSS. `--grid`: also the IEEE 14-bus AC grid
(`scs_jax.examples.ac_grid`, 82 readings, every single suspension; noisy draws, a gross
error in every other one) at the given batch sizes, the whole system and
`eliminate=True`. Prints JSON (one object, a row per case).
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
from pathlib import Path

_CASE = r"""
import json, resource, sys, time
import jax
jax.config.update("jax_enable_compilation_cache", False)
import numpy as np
sys.path.insert(0, {here!r})
import scs_jax as scs
from scs_jax import GlobalParity
from scs_jax.apps.spacecraft.model import spacecraft_model
from throughput import _faulty_readings

p, r = _faulty_readings({trials}, np.float32)
r = np.array(r)
rng = np.random.default_rng(0)
miss = rng.random(r.shape[0]) < {missing}
r[miss, rng.integers(0, r.shape[1], int(miss.sum()))] = np.nan
model = spacecraft_model(p)
mode = GlobalParity(deletion={deletion})

{timed}print(json.dumps({{
    "missing": {missing}, "deletion": {deletion}, "trials": r.shape[0],
    "trials_missing": int(miss.sum()), "detected": int(np.asarray(out.detected).sum()),
    "isolated": int(np.asarray(out.isolated).sum()),
    "first_call_s": round(first, 3), "warm_s": round(best, 5),
    "diagnoses_per_s": round(r.shape[0] / best, 1),
    "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
}}))
"""


_GRID = r"""
import json, resource, sys, time
import jax
jax.config.update("jax_enable_compilation_cache", False)
jax.config.update("jax_enable_x64", True)
import numpy as np
import scs_jax as scs
from scs_jax import GlobalParity
from scs_jax.examples.ac_grid import Branch, Grid, ac_grid_model

d = json.load(open({data!r}))
grid = Grid(d["n_buses"], [Branch(*b) for b in d["branches"]],
            [complex(g, b) for g, b in d["shunt"]], d["slack"])
model = ac_grid_model(grid, [tuple(m) for m in d["measurements"]])
truth = np.array(d["truth"])
sig = np.array([m[2] for m in d["measurements"]])
rng = np.random.default_rng(1)
z = truth + sig * rng.standard_normal(({trials}, truth.size))
z[::2, rng.integers(0, truth.size, ({trials} + 1) // 2)] += 20 * sig[0]
mode = GlobalParity(iterations=5, eliminate={eliminate})

{timed}print(json.dumps({{
    "model": "ieee14", "eliminate": {eliminate}, "trials": {trials},
    "candidates": len(out.candidate_names), "detected": int(np.asarray(out.detected).sum()),
    "first_call_s": round(first, 3), "warm_s": round(best, 5),
    "diagnoses_per_s": round({trials} / best, 1),
    "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
}}))
"""


# Both cases: `call()` diagnoses `{z}` with `mode`; the first call, then the best of
# `repeat` warm ones.
_TIMED = """def call():
    out = scs.diagnose(model, {z}, pfa={pfa}, mode=mode)
    jax.block_until_ready(out.suspects)
    return out

t0 = time.perf_counter()
out = call()
first = time.perf_counter() - t0
best = float("inf")
for _ in range({repeat}):
    t0 = time.perf_counter()
    call()
    best = min(best, time.perf_counter() - t0)
"""


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=2048)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", default=None, help="write the JSON here too")
    ap.add_argument(
        "--grid",
        type=int,
        nargs="*",
        default=None,
        help="also the IEEE 14-bus AC grid (tests/data), every single suspension, at these "
        "batch sizes (default 1 and 64), the whole system and eliminate=True",
    )
    args = ap.parse_args(argv)
    here = str(Path(__file__).resolve().parent)
    cases = [(0.0, True), (0.1, True), (0.5, True), (0.1, False)]
    rows = []
    for missing, deletion in cases:
        timed = _TIMED.format(z="r", pfa=0.001, repeat=args.repeat)
        code = _CASE.format(
            here=here, trials=args.trials, missing=missing, deletion=deletion, timed=timed
        )
        done = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, check=True
        )
        rows.append(json.loads(done.stdout.strip().splitlines()[-1]))
        print(json.dumps(rows[-1]), file=sys.stderr)
    base = rows[0]["diagnoses_per_s"]
    for row in rows:
        row["rate_vs_complete"] = round(row["diagnoses_per_s"] / base, 3)
    data = str(Path(here).parent / "tests" / "data" / "ieee14_pandapower.json")
    for trials in [] if args.grid is None else (args.grid or [1, 64]):
        for eliminate in (False, True):
            code = _GRID.format(data=data, trials=trials, eliminate=eliminate, repeat=args.repeat)
            done = subprocess.run(
                [sys.executable, "-c", code], capture_output=True, text=True, check=True
            )
            rows.append(json.loads(done.stdout.strip().splitlines()[-1]))
            print(json.dumps(rows[-1]), file=sys.stderr)
    result = {
        "command": "benchmarks/global_general.py " + " ".join(argv or sys.argv[1:]),
        "machine": f"{platform.machine()}, {platform.processor() or 'cpu'}",
        "cases": rows,
    }
    text = json.dumps(result, indent=1)
    print(text)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text + "\n")
    return result


if __name__ == "__main__":
    main()
