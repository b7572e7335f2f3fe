"""How the cost of a diagnosis grows with model size and candidate count.

Synthetic models of 10 to 1,000 objects (components + sensors):

- chain: gains x0 → x1 → … in series, a sensor at every node;
- tree: a binary tree of 2-input adders, a sensor at every node;
- spacecraft ×k: k independent copies of the thesis's Fig. 16 model.

Each trial carries one large sensor bias (chain, tree) or the throughput benchmark's
faults in copy 0 (spacecraft), so every trial is detected and isolated. For each model:
detection, isolation by "vmap" (every mask over the whole model) and by "planned"
(only what each suspension changes) — µs per diagnosis after compile, and compile time.
A second axis varies the number of candidates on the spacecraft (singles + a growing
share of the pairs). One JSONL line per finished point (`--out DIR`): an interrupted
run resumes where it stopped.

    .venv/bin/python benchmarks/scaling.py [--quick] [--out results/scaling]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

# Object counts. With the family kernels compile time stays near flat, so the default
# goes to 10,000 objects; the previous kernels are timed up to --old-max-objects.
SIZES = (10, 100, 1000, 10000)


def chain(n_objects: int):
    from scs_jax.model import Gain, Model, Sensor

    n = max((n_objects - 1) // 2, 1)
    # Gains near 1 (0.97 … 1.03), so values stay O(1) along a chain of thousands: with
    # gains growing along the chain the product overflows float32 resolution.
    comps = [Gain(f"g{i}", f"x{i - 1}", f"x{i}", 1.0 + 0.01 * (i % 7 - 3)) for i in range(1, n + 1)]
    sensors = [Sensor(f"s{i}", f"x{i}", 0.1) for i in range(n + 1)]
    return Model(comps, sensors).build()


def tree(n_objects: int):
    from scs_jax.model import Adder, Model, Sensor

    n_adders = max((n_objects - 1) // 3, 1)
    level, comps, k = [f"leaf{i}" for i in range(n_adders + 1)], [], 0
    nodes = list(level)
    while len(level) > 1:
        nxt = []
        for i in range(0, len(level) - 1, 2):
            out = f"n{k}"
            comps.append(Adder(f"add{k}", (level[i], level[i + 1]), out))
            nxt.append(out)
            nodes.append(out)
            k += 1
        if len(level) % 2:
            nxt.append(level[-1])
        level = nxt
    sensors = [Sensor(f"s_{v}", v, 0.1) for v in nodes]
    return Model(comps, sensors).build()


def replicated_spacecraft(k: int):
    """k copies of the spacecraft model, every name prefixed `c{j}.`."""
    from scs_jax.apps.spacecraft.model import spacecraft_model
    from scs_jax.model import Group, Model, Sensor

    one = spacecraft_model()
    comps, sensors, groups = [], [], []
    for j in range(k):
        pre = f"c{j}."

        def ren(names, pre=pre):
            return tuple(pre + n for n in names)

        for c in one.components:
            comps.append(
                dataclasses.replace(
                    c, name=pre + c.name, inputs=ren(c.inputs), outputs=ren(c.outputs)
                )
            )
        for s, node, sig in zip(
            one.sensor_names, one.sensor_node, np.asarray(one.sensor_sigma), strict=True
        ):
            sensors.append(Sensor(pre + s, pre + one.node_names[node], float(sig)))
        for g, members in zip(one.group_names, one.group_members, strict=True):
            groups.append(Group(pre + g, ren(one.object_names[m] for m in members)))
    return Model(comps, sensors, groups).build()


def _truth_readings(model, batch: int, seed: int) -> np.ndarray:
    """Readings of a chain or tree: consistent truth + N(0, σ²) + one 20σ sensor bias."""
    rng = np.random.default_rng(seed)
    n_s = model.n_sensors
    sigma = np.asarray(model.sensor_sigma)
    # Truth: random values at the chain's start or the tree's leaves, propagated forward.
    names = model.sensor_names
    roots = [i for i, s in enumerate(names) if s == "s0" or s.startswith("s_leaf")]
    truth = np.full((batch, n_s), np.nan)
    truth[:, roots] = rng.normal(1.0, 0.5, (batch, len(roots)))
    vals = _propagate_truth(model, truth)
    r = vals + rng.normal(0, 1, (batch, n_s)) * sigma
    which = rng.integers(0, n_s, batch)
    r[np.arange(batch), which] += 20 * sigma[which]
    return r


def _propagate_truth(model, truth: np.ndarray) -> np.ndarray:
    """Fill every sensor's true value by evaluating forward relations in schedule order."""
    out = truth.copy()
    node_val = {}
    for i, node in enumerate(model.sensor_node):
        if np.all(np.isfinite(out[:, i])):
            node_val[node] = out[:, i]
    rels = [c.relations() for c in model.components]
    for spec in model.relations:
        rel = rels[spec.component][spec.local]
        if spec.target in node_val or not all(s.node in node_val for s in spec.sources):
            continue
        x = [node_val[s.node] for s in spec.sources]
        node_val[spec.target] = np.asarray(jax.vmap(rel.fn)(*map(jnp.asarray, x)))
    for i, node in enumerate(model.sensor_node):
        out[:, i] = node_val[node]
    return out


def _spacecraft_readings(k: int, batch: int) -> np.ndarray:
    sys.path.insert(0, str(Path(__file__).parent))
    from throughput import _faulty_readings

    from scs_jax.apps.spacecraft import faults as F
    from scs_jax.apps.spacecraft.params import SpacecraftParams
    from scs_jax.apps.spacecraft.simulator import simulate

    _, faulty = _faulty_readings(batch, jnp.float32)
    blocks = [faulty]
    for j in range(1, k):
        sim = simulate(
            SpacecraftParams(), jax.random.PRNGKey(j), batch, F.no_fault(batch), dtype=jnp.float32
        )
        blocks.append(np.asarray(sim.readings))
    return np.concatenate(blocks, axis=1)


def _best(fn, repeat=2):
    """(compile_s, run_s): `scs_jax.timing.time_call`."""
    from scs_jax.timing import time_call

    return time_call(fn, repeat)


def measure_families(model, readings, candidates, *, plan_batch: int, rebuild=None):
    """`diagnose` end to end (family kernels, method "planned"): first call (compile +
    run) and warm µs per diagnosis; with `rebuild` (a function building the same model
    again), the first call on the rebuilt model, which should compile nothing."""
    from scs_jax import diagnose

    r = jnp.asarray(readings[:plan_batch], jnp.float32)
    # A family-wise false-alarm rate of ~5 % per trial, so that big models still
    # isolate their one fault (at 0.001 per node, a 5,000-node chain alarms ~5 times).
    pfa = min(1e-3, 0.05 / model.n_nodes)

    def run(m):
        d = diagnose(m, r, pfa=pfa, candidates=candidates)
        jax.block_until_ready(d.suspects)
        return d

    t0 = time.perf_counter()
    d = run(model)
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    run(model)
    warm = time.perf_counter() - t0
    out = {
        "first_call_s": first,
        "diagnose_us": 1e6 * warm / plan_batch,
        "diagnoses_per_s": plan_batch / warm,
        "detected_frac": float(np.mean(np.asarray(d.detected))),
        "isolated_frac": float(np.mean(np.asarray(d.isolated))),
        "pfa": pfa,
    }
    if rebuild is not None:
        t0 = time.perf_counter()
        again = rebuild()
        out["build_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        run(again)
        out["rebuilt_first_call_s"] = time.perf_counter() - t0
    return out, d


def measure(model, readings, candidates, *, max_units: int, vmap_batch: int, plan_batch: int):
    """µs per diagnosis of the earlier kernels, `diagnose(method="vmap")` and
    `diagnose(method="unrolled")` end to end (public API), their compile times, and
    detection alone (`detect`)."""
    from scs_jax import detect, diagnose, notices
    from scs_jax._testing import planned
    from scs_jax.suspensions import candidate_masks

    pfa = 0.001
    names, masks = candidate_masks(model, candidates)
    r = jnp.asarray(readings[:plan_batch], jnp.float32)
    rv = r[:vmap_batch]

    def run(x, method, chunk=None):
        return diagnose(model, x, pfa=pfa, candidates=candidates, method=method, chunk=chunk)

    with notices.quiet():
        det = _best(lambda: detect(model, r, pfa=pfa).reject)
        vm = _best(lambda: run(rv, "vmap", 64).suspects, 1)
        out = {
            "objects": model.n_objects,
            "candidates": len(names),
            "relations": len(model.relations),
            "nodes": model.n_nodes,
            "detected": float(np.mean(np.asarray(detect(model, r, pfa=pfa).reject).any(1))),
            "detect_us": 1e6 * det[1] / plan_batch,
            "detect_compile_s": det[0],
            "vmap_us": 1e6 * vm[1] / vmap_batch,
            "vmap_compile_s": vm[0],
        }
        # The unrolled kernel traces every candidate's changes: its size ("units",
        # relation evaluations + node tests) sets its compile time and memory; big ones
        # are skipped.
        units = planned.best_schedule(model, masks)[0].units  # the trials have complete readings
        out["planned_units"] = units
        if units <= max_units:
            got = _best(lambda: run(r, "unrolled").suspects)
            mine = np.asarray(run(r, "unrolled").suspects)[:vmap_batch]
            theirs = np.asarray(run(rv, "vmap", 64).suspects)
            out |= {
                "planned_us": 1e6 * got[1] / plan_batch,
                "planned_compile_s": got[0],
                "same_as_vmap": bool(np.array_equal(mine, theirs)),
            }
    return out


def main(argv=None):
    from scs_jax.studies.report import write_json

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=None, help="directory for scaling.jsonl / .json / .png")
    ap.add_argument(
        "--max-planned-units",
        type=int,
        default=1700,
        help="largest planned kernel (relations + node tests unrolled) to compile",
    )
    ap.add_argument("--sizes", default=None, help="object counts, e.g. 10,30,100,300")
    ap.add_argument(
        "--old-max-objects",
        type=int,
        default=100,
        help="also time the previous kernels (vmap, unrolled) up to this many objects",
    )
    ap.add_argument("--point", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--copies", default=None, help="spacecraft copies, e.g. 1,2,4,8")
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    jax.config.update("jax_enable_compilation_cache", False)

    from scs_jax.montecarlo import sweep

    sizes = (10, 30) if args.quick else SIZES
    copies = (1, 2) if args.quick else (1, 4, 16)
    if args.sizes:
        sizes = tuple(int(x) for x in args.sizes.split(","))
    if args.copies:
        copies = tuple(int(x) for x in args.copies.split(","))
    plan_batch = 1024 if args.quick else 4096
    points = [{"axis": "model", "family": f, "size": s} for f in ("chain", "tree") for s in sizes]
    points += [{"axis": "model", "family": "spacecraft", "size": k} for k in copies]
    n_pairs = (0, 100) if args.quick else (0, 100, 300)
    points += [{"axis": "candidates", "family": "spacecraft", "size": n} for n in n_pairs]

    def evaluate(pt):
        t0 = time.perf_counter()
        if pt["family"] == "spacecraft":
            k = pt["size"] if pt["axis"] == "model" else 1

            def build(k=k):
                return replicated_spacecraft(k)

            model = build()
            readings = _spacecraft_readings(k, plan_batch)
        else:
            fam = chain if pt["family"] == "chain" else tree

            def build(fam=fam):
                return fam(pt["size"])

            model = build()
            readings = _truth_readings(model, plan_batch, seed=pt["size"])
        build_first = time.perf_counter() - t0
        cands = "singles"
        if pt["axis"] == "candidates":
            from scs_jax.suspensions import candidate_masks

            pairs = [n for n in candidate_masks(model, "pairs")[0] if "+" in n]
            pick = np.random.default_rng(0).choice(len(pairs), pt["size"], replace=False)
            cands = list(model.candidate_names) + [tuple(pairs[i].split("+")) for i in sorted(pick)]
        fams, d = measure_families(model, readings, cands, plan_batch=plan_batch, rebuild=build)
        rec = {
            "objects": model.n_objects,
            "candidates": int(d.suspects.shape[1]),
            "relations": len(model.relations),
            "nodes": model.n_nodes,
            "build_and_readings_s": build_first,
            **fams,
        }
        if model.n_objects <= args.old_max_objects:
            # The previous kernels (per-relation lanes detection, vmap over masks, the
            # unrolled planned kernel), for the before/after columns.
            old = measure(
                model,
                readings,
                cands,
                max_units=args.max_planned_units,
                vmap_batch=64 if model.n_objects > 300 else 256,
                plan_batch=plan_batch,
            )
            rec |= {f"old_{k}": v for k, v in old.items() if k not in rec}
        import resource

        rec["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        print(json.dumps({**pt, **rec}), file=sys.stderr, flush=True)
        return rec

    if args.point is not None:  # one point in this (fresh) process
        print(json.dumps(evaluate(json.loads(args.point))))
        return None

    def fresh(pt):
        """A point in its own process: cold compiles, and its own peak memory."""
        import subprocess

        cmd = [sys.executable, __file__, "--point", json.dumps(pt)]
        cmd += ["--old-max-objects", str(args.old_max_objects)]
        cmd += ["--max-planned-units", str(args.max_planned_units)]
        cmd += ["--quick"] if args.quick else []
        done = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if done.returncode:
            raise RuntimeError(f"point {pt} failed:\n{done.stderr[-3000:]}")
        return json.loads(done.stdout.strip().splitlines()[-1])

    out = Path(args.out) if args.out else None
    recs = sweep(points, fresh, None if out is None else out / "scaling.jsonl", desc="scaling")
    rows = [{**r["point"], **r["result"]} for r in recs]
    summary = {"machine": str(jax.devices()[0]), "jax": jax.__version__, "rows": rows}
    summary["fits"] = _fits(rows)
    text = json.dumps(summary, indent=1)
    print(text)
    if out is not None:
        write_json(summary, out / "scaling.json", indent=1)
        _plot(rows, out / "scaling.png")
    return summary


def _fits(rows):
    """Log-log slopes: cost ∝ objects^slope (per family and method)."""
    fits = {}
    for fam in ("chain", "tree", "spacecraft"):
        sub = [r for r in rows if r["family"] == fam and r["axis"] == "model"]
        for key in (
            "diagnose_us",
            "first_call_s",
            "old_detect_us",
            "old_vmap_us",
            "old_planned_us",
            "old_planned_compile_s",
        ):
            pts = [(r["objects"], r[key]) for r in sub if key in r and r[key] > 0]
            if len(pts) >= 2:
                x, y = np.log([p[0] for p in pts]), np.log([p[1] for p in pts])
                fits[f"{fam}.{key}"] = float(np.polyfit(x, y, 1)[0])
    sub = [r for r in rows if r["axis"] == "candidates"]
    for key in ("diagnose_us", "old_planned_us"):
        pts = [(r["candidates"], r[key]) for r in sub if key in r]
        if len(pts) >= 2:
            x, y = np.log([p[0] for p in pts]), np.log([p[1] for p in pts])
            fits[f"candidates.{key}"] = float(np.polyfit(x, y, 1)[0])
    return fits


def _plot(rows, path):
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    fig, (ax1, ax2, ax3) = plt.subplots(1, 3, figsize=(15, 4.2))

    def by_model(ax, style, label):
        for fam, color in (("chain", "C0"), ("tree", "C1"), ("spacecraft", "C2")):
            sub = [r for r in rows if r["family"] == fam and r["axis"] == "model"]
            for key, st in style.items():
                pts = [(r["objects"], r[key]) for r in sub if key in r]
                if pts:
                    ax.loglog(*zip(*pts, strict=True), st, color=color, label=label(fam, key))

    by_model(ax3, {"first_call_s": "s-", "old_planned_compile_s": "x:"}, "{} {}".format)
    ax3.set_xlabel("objects")
    ax3.set_ylabel("s (first diagnose: compile + run; old: planned compile)")
    ax3.legend(fontsize=7)
    style = {"diagnose_us": "s-", "old_vmap_us": "o--", "old_planned_us": "x:"}
    by_model(ax1, style, lambda fam, key: f"{fam} {key[:-3]}")
    ax1.set_xlabel("objects (components + sensors)")
    ax1.set_ylabel("µs per diagnosis (singles + groups)")
    ax1.legend(fontsize=7)
    sub = [r for r in rows if r["axis"] == "candidates"]
    for key, st in style.items():
        pts = [(r["candidates"], r[key]) for r in sub if key in r]
        if pts:
            ax2.loglog(*zip(*pts, strict=True), st, label=key[:-3])
    ax2.set_xlabel("candidates (spacecraft: singles + pairs)")
    ax2.set_ylabel("µs per diagnosis")
    ax2.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    main()
