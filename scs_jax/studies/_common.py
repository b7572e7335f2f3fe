"""What the spacecraft studies share: per-point seeds, the least-squares line, the
command σ's of SPEC §10.3, and when the variants run."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from ..apps.spacecraft.params import SpacecraftParams


def point_seed(seed: int, *index: int) -> int:
    """An independent, reproducible seed for one study point."""
    return int(np.random.SeedSequence([seed, *index]).generate_state(1)[0])


def fit(x: Sequence[float], y: Sequence[float]) -> dict[str, float]:
    """Ordinary least-squares line y = slope·x + intercept and its r²."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    slope, intercept = np.polyfit(x, y, 1)
    res = y - (slope * x + intercept)
    ss = np.sum((y - y.mean()) ** 2)
    return {
        "slope": float(slope),
        "intercept": float(intercept),
        "r2": float(1 - np.sum(res**2) / ss) if ss > 0 else math.nan,
    }


def cmd_params(params: SpacecraftParams, sim: float, model: float) -> SpacecraftParams:
    """`params` with simulated command σ `sim` and model command σ `model` (SPEC §10.3).

    Equal σ's leave `cmd_model_sd` None, so the defaults (0, 0) give back `params`
    itself and today's compiled kernels."""
    sim, model = float(sim), float(model)
    return params.replace(cmd_sd=sim, cmd_model_sd=None if model == sim else model)


def sim_params(params: SpacecraftParams) -> SpacecraftParams:
    """`params` as the simulator needs them: `cmd_model_sd` (the model's alone) dropped,
    so every model σ_cmd shares one pytree structure and the simulator's kernels."""
    return params.replace(cmd_model_sd=None)


def variant_runs(quick: bool, variants: bool | None) -> bool:
    """Whether a study runs its variants: as asked, else when not quick."""
    return (not quick) if variants is None else variants


def value_range(points: Sequence[dict], key: str) -> list[float]:
    """[min, max] of `key` over `points` (the value of a [value, lo, hi]), NaNs left out."""
    vals = [p[key][0] if isinstance(p[key], list) else p[key] for p in points]
    vals = [v for v in vals if not math.isnan(v)]
    return [min(vals), max(vals)] if vals else [math.nan, math.nan]
