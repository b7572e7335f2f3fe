"""Chunked trial runs: the sampler's trials, checked, in fixed-shape chunks, diagnosed and
counted."""

from __future__ import annotations

import inspect
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any, NamedTuple

import jax
import numpy as np

from .. import notices
from .._validation import count as _count
from .._validation import seed as _seed
from ..diagnosis import Diagnosis, diagnose
from ..model import CompiledModel
from ..suspensions import candidate_masks
from ._metrics import Tally, tally


class Trials(NamedTuple):
    """A batch of trials: readings [n, n_sensors], which objects are faulty [n, n_objects]
    (all False: a nominal trial), and per-trial component params (or None)."""

    readings: Any
    faulty: np.ndarray
    params: Mapping[str, Mapping[str, Any]] | None = None


class Progress:
    """A dependency-free progress bar on stderr (silent when disabled)."""

    def __init__(self, total: int, desc: str = "", enabled: bool = True, stream=None):
        self.total, self.desc, self.enabled = total, desc, enabled
        self.done, self.t0 = 0, time.perf_counter()
        self.stream = sys.stderr if stream is None else stream

    def update(self, n: int = 1) -> None:
        self.done += n
        if self.enabled:
            frac = self.done / max(self.total, 1)
            bar = "#" * int(30 * frac)
            self.stream.write(
                f"\r{self.desc} [{bar:<30}] {self.done}/{self.total} "
                f"{time.perf_counter() - self.t0:6.1f}s"
            )
            if self.done >= self.total:
                self.stream.write("\n")
            self.stream.flush()

    def note(self, text: str) -> None:
        """Show `text` on the bar's line until the next update (e.g. while compiling)."""
        if self.enabled and self.done < self.total:
            self.stream.write(f"\r{self.desc} [{'':<30}] {self.done}/{self.total} {text}")
            self.stream.flush()


def _check_candidates(candidates: Any) -> None:
    """Types only (names are checked by `candidate_masks`)."""
    if isinstance(candidates, str):
        return
    ok = isinstance(candidates, Sequence) and all(
        isinstance(c, str) or (isinstance(c, Sequence) and c and all(isinstance(n, str) for n in c))
        for c in candidates
    )
    if not ok:
        raise TypeError(
            "candidates must be 'singles', 'pairs', or a list whose entries are names or "
            f"tuples of names; got {candidates!r}."
        )


def trial_keys(seed: int, n_trials: int) -> jax.Array:
    """The keys of trials 0..n−1 of a run with `seed`: split(PRNGKey(seed), n)."""
    return jax.random.split(jax.random.PRNGKey(seed), n_trials)


def _check_trials(trials: Any, size: int, model: CompiledModel) -> None:
    """Raise, naming the sampler's output, unless `trials` is a Trials of `size` trials:
    readings [size, n_sensors] float, faulty [size, n_objects] of 0/1 (bool)."""
    if not isinstance(trials, Trials):
        raise TypeError(
            "the sampler must return Trials(readings, faulty, params); "
            f"got {type(trials).__name__}."
        )
    want = (size, model.n_sensors)
    shape = np.shape(trials.readings)
    if shape != want:
        raise ValueError(
            f"the sampler's Trials.readings has shape {shape}; expected {want}: one row per "
            f"key it was given, one column per sensor of the model ({model.n_sensors})."
        )
    r = trials.readings
    dtype = r.dtype if isinstance(r, np.ndarray | jax.Array) else np.asarray(r).dtype
    if not np.issubdtype(dtype, np.floating):
        raise TypeError(
            f"the sampler's Trials.readings must be floating point (NaN = missing); got {dtype}."
        )
    faulty = np.asarray(trials.faulty)
    want = (size, model.n_objects)
    if faulty.shape != want:
        raise ValueError(
            f"the sampler's Trials.faulty has shape {faulty.shape}; expected {want}: one row "
            f"per trial, one column per object of the model (components then sensors, "
            f"{model.n_objects})."
        )
    if faulty.dtype != bool and not (
        faulty.dtype.kind in "iuf" and np.all((faulty == 0) | (faulty == 1))
    ):
        raise ValueError(
            "the sampler's Trials.faulty must be booleans (or 0/1): which objects are faulty; "
            f"got dtype {faulty.dtype}."
        )


def _check_model_and_sampler(model, sampler, returns: str) -> None:
    if not isinstance(model, CompiledModel):
        raise TypeError(f"model must be a built model (Model.build()); got {type(model).__name__}.")
    if not callable(sampler):
        raise TypeError(f"sampler must be callable(keys, index) -> {returns}; got {sampler!r}.")


def chunks(
    model: CompiledModel,
    sampler: Callable[[jax.Array, np.ndarray], Trials],
    n_trials: int,
    *,
    seed: int,
    chunk_size: int,
    pad_to: int | None = None,
) -> Iterator[tuple[int, int, Trials]]:
    """(start, n, trials) over fixed-shape chunks of sampled, checked trials: the one
    chunk-and-pad loop of `run`, the studies and `scs_jax.tuning`.

    Trial t is drawn from key t of `trial_keys(seed, n_trials)`, whatever the chunking.
    Every chunk has `pad_to` rows (default min(chunk_size, n_trials)), the last one
    padded by repeating its last trial, so each chunk shape compiles once; only the
    first n rows of a chunk are trials to count.
    """
    keys = trial_keys(seed, n_trials)
    size = min(chunk_size, n_trials) if pad_to is None else pad_to
    for start in range(0, n_trials, chunk_size):
        n = min(chunk_size, n_trials - start)
        index = np.minimum(np.arange(start, start + size), start + n - 1)
        trials = sampler(keys[index], index)
        _check_trials(trials, size, model)
        yield start, n, trials


def diagnosed_chunks(
    model: CompiledModel,
    sampler: Callable[[jax.Array, np.ndarray], Trials],
    n_trials: int,
    *,
    seed: int,
    chunk_size: int,
    pad_to: int | None = None,
    **diagnose_kwargs: Any,
) -> Iterator[tuple[int, Diagnosis, np.ndarray]]:
    """(start, diagnosis, faulty) per chunk of `chunks`, padded rows dropped: `diagnose`
    of each chunk's readings with its params and `diagnose_kwargs`."""
    for start, n, trials in chunks(
        model, sampler, n_trials, seed=seed, chunk_size=chunk_size, pad_to=pad_to
    ):
        with notices.quiet():  # a progress bar says it
            diag = diagnose(model, trials.readings, params=trials.params, **diagnose_kwargs)
        diag = jax.tree.map(lambda a, n=n: a[:n], diag)
        yield start, diag, np.asarray(trials.faulty, dtype=bool)[:n]


_RUN_OWNS = ("readings", "params", "candidates")  # diagnose arguments run() sets itself


def run(
    model: CompiledModel,
    sampler: Callable[[jax.Array, np.ndarray], Trials],
    n_trials: int,
    *,
    seed: int = 0,
    chunk_size: int = 10_000,
    progress: bool = False,
    candidates: str | Sequence = "singles",
    by_fault: bool = False,
    **diagnose_kwargs: Any,
) -> Tally | dict[str, Tally]:
    """Diagnose `n_trials` sampled trials in chunks and count them.

    Args:
        sampler: `sampler(keys [n], index [n]) -> Trials`. Its output is checked
            (readings [n, n_sensors] float, faulty [n, n_objects] bool) before diagnosis.
        n_trials: an integer >= 0 (Python or NumPy).
        seed: an integer in [-2**63, 2**63).
        chunk_size: trials per chunk (memory bound), an integer >= 1. Results do not
            depend on it.
        by_fault: also count per fault mode: returns {"all": Tally, "nominal": Tally,
            "<faulty objects joined by +>": Tally, …} (`metrics` of each), in order of
            first appearance.
        diagnose_kwargs: passed to `diagnose` (pfa=…, test=…, …).

    Options are checked before any trial is sampled; a bad one raises `TypeError` or
    `ValueError` naming it.
    """
    _check_model_and_sampler(model, sampler, "Trials")
    n_trials = _count("n_trials", n_trials, 0)
    chunk_size = _count("chunk_size", chunk_size, 1)
    seed = _seed(seed)
    if not isinstance(progress, bool):
        raise TypeError(f"progress must be True or False; got {progress!r}.")
    if not isinstance(by_fault, bool):
        raise TypeError(f"by_fault must be True or False; got {by_fault!r}.")
    _check_candidates(candidates)
    known = set(inspect.signature(diagnose).parameters) - {"model", *_RUN_OWNS}
    unknown = sorted(set(diagnose_kwargs) - known)
    if unknown:
        raise TypeError(
            f"run got unknown option(s) {unknown}: besides its own (seed, chunk_size, "
            f"progress, candidates) it passes only diagnose's {sorted(known)}."
        )
    _, masks = candidate_masks(model, candidates)
    total = Tally()
    modes: dict[str, Tally] = {}
    bar = Progress(n_trials, "trials", progress)
    bar.note(_COMPILING)  # the first chunk compiles
    for _, diag, faulty in diagnosed_chunks(
        model,
        sampler,
        n_trials,
        seed=seed,
        chunk_size=chunk_size,
        candidates=candidates,
        **diagnose_kwargs,
    ):
        total = total.merge(tally(diag, faulty, masks))
        if by_fault:
            for name, rows in _fault_modes(model, faulty).items():
                part = tally(jax.tree.map(lambda a, rows=rows: a[rows], diag), faulty[rows], masks)
                modes[name] = modes.get(name, Tally()).merge(part)
        bar.update(faulty.shape[0])
    return {"all": total, **modes} if by_fault else total


_COMPILING = "first chunk: compiling this model's kernels (cached afterwards)…"


def _fault_modes(model: CompiledModel, faulty: np.ndarray) -> dict[str, np.ndarray]:
    """{fault mode name: trial rows}: "nominal", or the faulty objects joined by "+"."""
    names = np.asarray(model.object_names, dtype=object)
    keys = ["+".join(names[row]) or "nominal" for row in faulty]
    out: dict[str, list[int]] = {}
    for i, k in enumerate(keys):
        out.setdefault(k, []).append(i)
    return {k: np.asarray(v) for k, v in out.items()}
