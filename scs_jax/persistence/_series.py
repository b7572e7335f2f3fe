"""The rules over a diagnosed series: `windowed` applies a detection and an isolation
rule and takes the reconfiguration decision (`SeriesVerdict`); `nominal_steps`."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ._rules import _int, first_step, rule


class SeriesVerdict(NamedTuple):
    """Rules applied to a series of B trajectories, T steps, C candidates."""

    alarm: np.ndarray  # [B, T] bool: the detection rule fires
    first_detection: np.ndarray  # [B] int: first alarm step, -1 never
    isolating: np.ndarray  # [B, T, C] bool: the isolation rule fires for candidate c
    first_isolation: np.ndarray  # [B] int: first step some candidate isolates, -1 never
    suspects: np.ndarray  # [B, C] bool: candidates isolating at first_isolation
    final_suspects: np.ndarray  # [B, C] bool: candidates isolating at the last step


def _array(name: str, x, shape: str, kind: type = np.bool_) -> np.ndarray:
    """`x` as an array of `kind` (bool or integer) with the rank of `shape`, else raise."""
    a = np.asarray(x)
    if not np.issubdtype(a.dtype, kind) or a.ndim != shape.count(",") + 1:
        what = "a bool" if kind is np.bool_ else "an int"
        raise ValueError(f"{name} must be {what} array {shape}; got shape {a.shape} {a.dtype}")
    return a


def windowed(detected, suspects, detection=None, isolation=None) -> SeriesVerdict:
    """Persistence rules over per-step verdicts (§5.2).

    detected [B, T] bool, suspects [B, T, C] bool (T >= 1); detection and isolation are
    rule specs (see `rule`); isolation defaults to the detection rule, applied to each
    candidate's suspect sequence.
    """
    det = _array("detected", detected, "[B, T]")
    sus = _array("suspects", suspects, "[B, T, C]")
    if sus.shape[:2] != det.shape or det.shape[1] == 0:
        raise ValueError(
            f"suspects [B, T, C] must match detected [B, T] with T >= 1; got suspects "
            f"{sus.shape}, detected {det.shape}"
        )
    detection = rule(detection)
    isolation = detection if isolation is None else rule(isolation)
    alarm = detection.apply(det)
    isolating = np.moveaxis(isolation.apply(np.moveaxis(sus, 1, -1)), -1, 1)
    first_iso = first_step(isolating.any(axis=-1))
    at_first = isolating[np.arange(det.shape[0]), np.maximum(first_iso, 0)]
    return SeriesVerdict(
        alarm=alarm,
        first_detection=first_step(alarm),
        isolating=isolating,
        first_isolation=first_iso,
        suspects=at_first & (first_iso >= 0)[:, None],
        final_suspects=isolating[:, -1].copy(),
    )


def nominal_steps(onset, n_steps: int) -> np.ndarray:
    """onset [B] int (-1: no fault) -> fault_free [B, n_steps] bool: steps before the onset."""
    on = _array("onset", onset, "[B]", np.integer)
    t = np.arange(_int("n_steps", n_steps))
    return (on[:, None] < 0) | (t < on[:, None])
