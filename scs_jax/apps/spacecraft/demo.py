"""`make demo`: the spacecraft model (thesis ch. 4) under nominal trials and each fault class.

Prints a table of detection and isolation metrics with 95 % Wilson intervals and writes
a bar chart. A few thousand trials; under two minutes on a 2-core laptop, most of it the
one-time XLA compile.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ...montecarlo import metrics, run
from . import faults as F
from .model import spacecraft_model
from .params import MIMU_ACCEL_SD, SpacecraftParams
from .scenarios import sampler

__all__ = ["FAULT_CLASSES", "demo"]

FAULT_CLASSES = {
    "nominal": lambda n: F.no_fault(n),
    "thruster 5 stuck off": lambda n: F.thruster_stuck_off(n, 5),
    "thruster 5 stuck on": lambda n: F.thruster_stuck_on(n, 5),
    "accel_x bias 9σ": lambda n: F.sensor_bias(n, "accel_x", 9 * MIMU_ACCEL_SD),
    "temp_5 bias 50 K": lambda n: F.sensor_bias(n, "temp_5", 50.0),
    "GPS bias 10 m (group)": lambda n: F.group_bias(n, ("gps_x", "gps_y", "gps_z"), 10.0),
}


def _pct(ci) -> str:
    p, lo, hi = ci
    return f"{100 * p:5.1f} [{100 * lo:5.1f}, {100 * hi:5.1f}]"


def demo(trials: int = 2000, pfa: float = 0.003, seed: int = 0, out: str | Path = "results"):
    """Run every fault class with `trials` trials (nominal: 2×) and print the table.

    Raises ValueError before any work if `trials` is not an integer >= 1 or `pfa` not
    in (0, 1).
    """
    if isinstance(trials, bool) or not isinstance(trials, int | np.integer) or trials < 1:
        raise ValueError(f"demo: trials must be an integer >= 1; got {trials!r}.")
    if isinstance(pfa, bool) or not isinstance(pfa, int | float | np.number) or not 0 < pfa < 1:
        raise ValueError(f"demo: pfa must lie in (0, 1); got {pfa!r}.")
    t0 = time.perf_counter()
    params = SpacecraftParams()
    model = spacecraft_model(params)
    print(
        f"Spacecraft GNC model (thesis Fig. 16): {model.n_nodes} nodes, {model.n_sensors} "
        f"sensors, {len(model.component_names)} components, {len(model.candidate_names)} "
        f"candidates; node P(FA) = {pfa}, chi-square test (SCS)."
    )
    rows = {}
    for i, (name, make) in enumerate(FAULT_CLASSES.items()):
        n = 2 * trials if name == "nominal" else trials
        faults = make(n)
        rows[name] = metrics(
            run(model, sampler(model, params, faults), n, seed=seed + i, chunk_size=trials, pfa=pfa)
        )
    head = (
        f"{'fault class':24s} {'trials':>6s}  {'detected % [95% CI]':22s} "
        f"{'correct isol. % of detected':28s} {'mean suspects':>13s}"
    )
    print(head)
    print("-" * len(head))
    for name, m in rows.items():
        n = m["trials"]["nominal"] + m["trials"]["faulty"]
        if name == "nominal":
            print(f"{name:24s} {n:6d}  {_pct(m['pfa']):22s} {'(false alarms)':28s} {'':>13s}")
        else:
            det = [1 - m["pmd"][0], 1 - m["pmd"][2], 1 - m["pmd"][1]]
            print(
                f"{name:24s} {n:6d}  {_pct(det):22s} "
                f"{_pct(m['correct_isolation_detected']):28s} {m['mean_suspects']:13.2f}"
            )
    path = _plot(rows, Path(out))
    if path:
        print(f"plot: {path}")
    print(f"({time.perf_counter() - t0:.1f} s, including the one-time XLA compile)")
    return rows


def _plot(rows, out: Path) -> Path | None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    names = [n for n in rows if n != "nominal"]
    det = [100 * (1 - rows[n]["pmd"][0]) for n in names]
    iso = [100 * rows[n]["correct_isolation_detected"][0] for n in names]
    fig, ax = plt.subplots(figsize=(8, 4))
    x = range(len(names))
    ax.bar([i - 0.2 for i in x], det, 0.4, label="detected %")
    ax.bar([i + 0.2 for i in x], iso, 0.4, label="correct isolation % (of detected)")
    ax.set_xticks(list(x), names, rotation=20, ha="right", fontsize=8)
    ax.set_ylim(0, 105)
    ax.set_title(
        f"SCS on the spacecraft model; nominal P(FA) = {100 * rows['nominal']['pfa'][0]:.2f} %"
    )
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    out.mkdir(parents=True, exist_ok=True)
    path = out / "demo.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
