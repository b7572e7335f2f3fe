"""Monte Carlo over trajectories: chunked `diagnose_series` runs and their time metrics.

    tally = run_series(model, sampler, 10_000, carry=carry, rules=("per-step", "3-of-5"))
    series_metrics(tally)["3-of-5"]["time_to_detect"]

A *sampler* makes trajectories: `sampler(keys, index) -> SeriesTrials`, one PRNG key per
trajectory and their global indices, as `montecarlo.run`'s samplers do for single
steps; trajectory b depends on its key alone, so a run in chunks equals one unchunked
run exactly (the tally keeps per-trajectory outcomes; counts add). Sweeps over
settings are `scs_jax.montecarlo.sweep` with an `evaluate` that calls `run_series`
and `series_metrics` (one JSON line per finished point, resumable).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any, NamedTuple

import jax
import numpy as np

from .. import notices
from .. import persistence as ps
from .._validation import count as _count
from .._validation import seed as _seed
from ..model import CompiledModel
from ..suspensions import candidate_masks
from ..timeseries import Carry, diagnose_series
from ._run import _COMPILING, Progress, _check_candidates, _check_model_and_sampler, trial_keys

__all__ = ["SeriesTally", "SeriesTrials", "run_series", "series_metrics"]


class SeriesTrials(NamedTuple):
    """A batch of trajectories: readings [n, T, n_sensors]; onset [n] (first faulty
    step, −1 nominal); faulty [n, n_objects] (which objects the fault is in); inputs
    [n, T, k] or None (to `Carry.update`); params (fixed per trajectory) or None."""

    readings: Any
    onset: np.ndarray
    faulty: np.ndarray
    inputs: Any = None
    params: Mapping[str, Mapping[str, Any]] | None = None


class SeriesTally(NamedTuple):
    """Per rule: fault-free step counts and per-trajectory outcomes; `merge` joins chunks.

    counts[rule]: {"steps", "alarms", "onsets"} over fault-free steps.
    outcomes[rule]: {name: [n]} per trajectory: onset, first_detection, first_isolation,
        found (the rule fires within the deadline of the onset), correct / exact /
        n_suspects at the decision and at the end (`persistence.correct_isolation`).
    """

    rules: tuple[str, ...]
    deadline: int
    dt_s: float
    counts: dict
    outcomes: dict

    def merge(self, other: SeriesTally) -> SeriesTally:
        counts = {
            r: {k: self.counts[r][k] + other.counts[r][k] for k in self.counts[r]}
            for r in self.rules
        }
        outcomes = {
            r: {k: np.concatenate([self.outcomes[r][k], other.outcomes[r][k]]) for k in v}
            for r, v in self.outcomes.items()
        }
        return self._replace(counts=counts, outcomes=outcomes)


def _check_trials(trials, n: int, steps: int | None, model: CompiledModel) -> None:
    if not isinstance(trials, SeriesTrials):
        raise TypeError(
            "the sampler must return SeriesTrials(readings, onset, faulty, inputs, params); "
            f"got {type(trials).__name__}."
        )
    shape = np.shape(trials.readings)
    if len(shape) != 3 or shape[0] != n or shape[2] != model.n_sensors:
        raise ValueError(
            f"the sampler's SeriesTrials.readings has shape {shape}; expected "
            f"({n}, steps, {model.n_sensors}): one trajectory per key it was given."
        )
    if steps is not None and shape[1] != steps:
        raise ValueError(f"the sampler returned {shape[1]} steps; an earlier chunk had {steps}.")
    if np.shape(trials.onset) != (n,):
        raise ValueError(
            f"SeriesTrials.onset must have shape ({n},); got {np.shape(trials.onset)}."
        )
    if np.shape(trials.faulty) != (n, model.n_objects):
        raise ValueError(
            f"SeriesTrials.faulty must have shape ({n}, {model.n_objects}) (components then "
            f"sensors); got {np.shape(trials.faulty)}."
        )


def _outcomes(out, onset, covers, deadline: int, rules) -> tuple[dict, dict]:
    steps = out.detected.shape[1]
    free = ps.nominal_steps(onset, steps)
    faulty = onset >= 0
    counts, outcomes = {}, {}
    for r in rules:
        v = out.window(r)
        before = np.concatenate([np.zeros_like(v.alarm[:, :1]), v.alarm[:, :-1]], axis=1)
        counts[r] = {
            "steps": int(free.sum()),
            "alarms": int((v.alarm & free).sum()),
            "onsets": int((v.alarm & ~before & free).sum()),
        }
        t = np.arange(steps)
        lo, hi = onset[:, None], onset[:, None] + deadline
        found = np.any(v.alarm & (t >= lo) & (t <= hi), axis=1) & faulty
        o = {
            "onset": onset,
            "first_detection": v.first_detection,
            "first_isolation": v.first_isolation,
            "found": found,
        }
        for when, sus in (("decision", v.suspects), ("end", v.final_suspects)):
            hit = sus & covers
            o[f"correct_{when}"] = hit.any(axis=1)
            o[f"exact_{when}"] = sus.any(axis=1) & ~np.any(sus & ~covers, axis=1)
            o[f"n_suspects_{when}"] = sus.sum(axis=1)
        outcomes[r] = o
    return counts, outcomes


def run_series(
    model: CompiledModel,
    sampler: Callable[[jax.Array, np.ndarray], SeriesTrials],
    n_trajectories: int,
    *,
    carry: Carry | None = None,
    rules: Sequence[str] = ("per-step", "3-of-5"),
    deadline: int = 10,
    dt_s: float = 1.0,
    seed: int = 0,
    chunk_size: int = 2048,
    progress: bool = False,
    candidates: str | Sequence = "singles",
    **diagnose_kwargs: Any,
) -> SeriesTally:
    """Diagnose `n_trajectories` sampled trajectories in chunks and tally them per rule.

    Args:
        sampler: `sampler(keys [n], index [n]) -> SeriesTrials` (checked before use).
        carry: the state carried between steps (`scs_jax.timeseries.Carry`), or None.
        rules: persistence rules ("per-step", "3-of-5", …; `scs_jax.persistence.rule`),
            each applied to detection and isolation.
        deadline: steps after the onset within which a fault must be found
            (`persistence.missed_within`). dt_s: seconds per step (alarms per hour).
        chunk_size: trajectories per chunk (memory bound); results do not depend on it.
        diagnose_kwargs: to `diagnose_series` (pfa=…, test=…, mode=…).
    """
    _check_model_and_sampler(model, sampler, "SeriesTrials")
    n = _count("n_trajectories", n_trajectories, 0)
    chunk_size = _count("chunk_size", chunk_size, 1)
    deadline = _count("deadline", deadline, 0)
    seed = _seed(seed)
    _check_candidates(candidates)
    names = tuple(ps.rule(r).name for r in rules)
    if not names:
        raise ValueError("rules must name at least one persistence rule.")
    _, masks = candidate_masks(model, candidates)
    total = SeriesTally(names, deadline, float(dt_s), {}, {})
    keys = trial_keys(seed, n)
    bar = Progress(n, "trajectories", progress)
    steps = None
    for start in range(0, n, chunk_size):
        index = np.arange(start, min(start + chunk_size, n))
        trials = sampler(keys[index], index)
        _check_trials(trials, index.size, steps, model)
        if start == 0:
            bar.note(_COMPILING)
        steps = np.shape(trials.readings)[1]
        with notices.quiet():  # the bar says it
            out = diagnose_series(
                model,
                trials.readings,
                carry=carry,
                inputs=trials.inputs,
                params=trials.params,
                candidates=candidates,
                **diagnose_kwargs,
            )
        faulty = np.asarray(trials.faulty, bool)
        covers = ~np.any(faulty[:, None, :] & ~masks[None], axis=2) & faulty.any(axis=1)[:, None]
        counts, outcomes = _outcomes(
            out, np.asarray(trials.onset, np.int64), covers, deadline, names
        )
        part = total._replace(counts=counts, outcomes=outcomes)
        total = part if not total.counts else total.merge(part)
        bar.update(index.size)
    if not total.counts:  # no trajectory: empty outcomes per rule
        empty = {"steps": 0, "alarms": 0, "onsets": 0}
        total = total._replace(
            counts={r: dict(empty) for r in names}, outcomes={r: None for r in names}
        )
    return total


def series_metrics(t: SeriesTally, level: float = 0.95) -> dict:
    """Per rule: false alarms (per step, onsets per hour), time to detect and to isolate,
    P(MD) within the deadline, correct isolation at the decision and at the end, each
    with its interval at `level` (`scs_jax.persistence`)."""
    out = {}
    for r in t.rules:
        c, o = t.counts[r], t.outcomes[r]
        rate, rate_ci = ps.proportion_interval(c["alarms"], c["steps"], level)
        hours = c["steps"] * t.dt_s / 3600
        per_hour = c["onsets"] / hours if hours else float("nan")
        hour_ci = (
            [x / hours for x in ps.poisson_interval(c["onsets"], level)] if hours else [np.nan] * 2
        )
        row = {
            "false_alarm": {
                "rate_per_step": rate,
                "rate_per_step_ci": rate_ci,
                "onsets_per_hour": per_hour,
                "onsets_per_hour_ci": hour_ci,
                "n_steps": c["steps"],
                "n_onsets": c["onsets"],
            }
        }
        if o is not None and (o["onset"] >= 0).any():
            faulty = o["onset"] >= 0
            n_f = int(faulty.sum())
            missed, missed_ci = ps.proportion_interval(
                int((~o["found"] & faulty).sum()), n_f, level
            )
            row["time_to_detect"] = ps.time_to(o["first_detection"], o["onset"], level)
            row["time_to_isolate"] = ps.time_to(o["first_isolation"], o["onset"], level)
            row["missed_within_deadline"] = {
                "p_missed": missed,
                "p_missed_ci": missed_ci,
                "deadline": t.deadline,
                "n_faulty": n_f,
            }
            for when in ("decision", "end"):
                p, ci = ps.proportion_interval(int(o[f"correct_{when}"][faulty].sum()), n_f, level)
                e, eci = ps.proportion_interval(int(o[f"exact_{when}"][faulty].sum()), n_f, level)
                row[f"isolation_at_{when}"] = {
                    "correct": p,
                    "correct_ci": ci,
                    "exact": e,
                    "exact_ci": eci,
                    "mean_suspects": float(o[f"n_suspects_{when}"][faulty].mean()),
                    "n_faulty": n_f,
                }
        out[r] = row
    return out
