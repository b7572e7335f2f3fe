"""Monte Carlo harness: chunked trial runs, metrics with confidence intervals, sweeps.

    tally = run(model, sampler, n_trials=100_000, seed=0, pfa=0.003)
    print(metrics(tally))

A *sampler* makes the trials: `sampler(keys, index) -> Trials`, with one PRNG key per
trial and the trials' global indices (so per-trial fault tables can be sliced). Trial t
depends on its key alone, so a run in chunks equals one unchunked run bit for bit, and
memory stays bounded (one chunk of readings and diagnoses at a time).

Sweeps write one JSON line per finished point and skip finished points when rerun, so
an interrupted sweep resumes without redoing or losing work: killed at any byte, it
keeps every finished point, and processes sharing a file write each point once.

Bad options raise `TypeError` / `ValueError` naming the argument before any work, and
the sampler's output is checked before it is diagnosed (see docs/bad_input.md).
"""

from __future__ import annotations

import concurrent.futures
import errno
import hashlib
import inspect
import json
import math
import os
import sys
import time
import warnings
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import jax
import numpy as np

from . import notices
from .engine import Diagnosis, diagnose
from .model import CompiledModel
from .suspensions import candidate_masks

try:
    import fcntl
except ImportError:  # not POSIX: sweeps take no lock
    fcntl = None

__all__ = [
    "Tally",
    "Trials",
    "chunks",
    "diagnosed_chunks",
    "false_alarms",
    "fom_interval",
    "metrics",
    "run",
    "sweep",
    "tally",
    "trial_keys",
    "wilson",
]


class Trials(NamedTuple):
    """A batch of trials: readings [n, n_sensors], which objects are faulty [n, n_objects]
    (all False: a nominal trial), and per-trial component params (or None)."""

    readings: Any
    faulty: np.ndarray
    params: Mapping[str, Mapping[str, Any]] | None = None


class Tally(NamedTuple):
    """Integer counts; add tallies of chunks with `+` via `Tally.merge`."""

    nominal: int = 0  # trials with no fault
    false_alarms: int = 0  # nominal trials detected
    faulty: int = 0  # trials with a fault
    detected: int = 0  # faulty trials detected
    correct: int = 0  # faulty trials whose faulty objects a suspect covers
    suspects: int = 0  # suspects summed over detected faulty trials
    extra: int = 0  # suspects beyond one covering suspect, over detected faulty trials
    isolation_failed: int = 0  # detected trials (any) with no suspect
    any_detected: int = 0  # detected trials, nominal or faulty
    extra_correct: int = 0  # suspects beyond the covering one, over correct isolations

    def merge(self, other: Tally) -> Tally:
        return Tally(*(a + b for a, b in zip(self, other, strict=True)))


def tally(diag: Diagnosis, faulty: np.ndarray, masks: np.ndarray) -> Tally:
    """Count one batch.

    A suspect *covers* a trial's fault when the objects it suspends include every faulty
    object (a group covers a fault of its members); the isolation is correct when some
    suspect covers the fault.
    """
    det = np.asarray(diag.detected)
    sus = np.asarray(diag.suspects)
    faulty = np.asarray(faulty, dtype=bool)
    has_fault = faulty.any(axis=1)
    # covers[t, k]: candidate k suspends every faulty object of trial t.
    covers = ~np.any(faulty[:, None, :] & ~masks[None, :, :], axis=2) & has_fault[:, None]
    correct = np.any(sus & covers, axis=1)
    n_sus = sus.sum(axis=1)
    df = det & has_fault
    return Tally(
        nominal=int((~has_fault).sum()),
        false_alarms=int((det & ~has_fault).sum()),
        faulty=int(has_fault.sum()),
        detected=int(df.sum()),
        correct=int(correct.sum()),
        suspects=int(n_sus[df].sum()),
        extra=int((n_sus - correct)[df].sum()),
        isolation_failed=int((det & ~np.asarray(diag.isolated)).sum()),
        any_detected=int(det.sum()),
        extra_correct=int((n_sus - 1)[df & correct].sum()),
    )


def wilson(k: int, n: int, level: float = 0.95) -> tuple[float, float, float]:
    """Proportion k/n with its Wilson score interval: (p, lo, hi); NaNs when n = 0."""
    if n == 0:
        return (math.nan, math.nan, math.nan)
    from scipy.stats import norm

    z = float(norm.ppf(0.5 + level / 2))
    p = k / n
    denom = 1 + z**2 / n
    centre = (p + z**2 / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / denom
    # Clamp: rounding can put a bound a hair past p when k = 0 or k = n.
    return (p, min(p, max(0.0, centre - half)), max(p, min(1.0, centre + half)))


def false_alarms(
    model: CompiledModel,
    readings,
    *,
    pfa: float = 0.01,
    mode: Any = "one_pass",
    level: float = 0.95,
    params: Mapping[str, Mapping[str, Any]] | None = None,
) -> list[dict]:
    """Each test's rejection rate on nominal readings [n, n_sensors] against the P(FA)
    it was asked for: one row per test (one-pass: the tested nodes; global: the model)
    with `rate`, its Wilson interval `lo`/`hi`, `requested`, and `consistent` (the
    requested P(FA) lies in the interval). A node whose values share a reading
    (`CompiledModel.lint`) shows up here as an excess."""
    from .engine import detect, resolve_mode

    stats = detect(model, readings, pfa=pfa, mode=mode, params=params)
    reject, dof = np.asarray(stats.reject), np.asarray(stats.dof)
    names = resolve_mode(mode).test_names(model)
    n = reject.shape[0]
    rows = []
    for j, name in enumerate(names):
        if not np.any(dof[:, j] >= 1):
            continue  # never tested
        p, lo, hi = wilson(int(reject[:, j].sum()), n, level)
        rows.append(
            {
                "test": name,
                "rate": p,
                "lo": lo,
                "hi": hi,
                "requested": float(pfa),
                "consistent": bool(lo <= pfa <= hi),
                "trials": n,
            }
        )
    return rows


def fom_interval(pfa: Sequence[float], pmd: Sequence[float], c1: float = 1.0, c2: float = 1.0):
    """The FOM (Eq. 3.6) of P(FA) and P(MD), each [value, lo, hi], with its interval: the
    two half-widths combined in quadrature (independent trial sets). [fom, lo, hi]."""
    f = 1 - (c1 * pfa[0] + c2 * pmd[0]) / (c1 + c2)
    half = math.hypot(c1 * (pfa[2] - pfa[1]) / 2, c2 * (pmd[2] - pmd[1]) / 2) / (c1 + c2)
    return [f, f - half, f + half]


def metrics(t: Tally, *, c1: float = 1.0, c2: float = 1.0, level: float = 0.95) -> dict:
    """System-level metrics with `level` confidence intervals ([value, lo, hi]).

    pfa: false alarms / nominal trials. pmd: undetected / faulty trials.
    fom: Eq. 3.6 from them; its interval combines the two Wilson half-widths in
        quadrature (independent trial sets).
    correct_isolation_detected / _all: correct isolations over detected faulty trials /
        over all faulty trials (SPEC §10.9: both denominators).
    mean_suspects, mean_extra_suspects: over detected faulty trials (a trial with no
        suspect counts 0 extra); mean_extra_suspects_correct: over correct isolations
        (the size of the superstructure beyond the faulty object).
    isolation_failed: detected trials (nominal or faulty) with no suspect, over detected.
    """
    pfa = wilson(t.false_alarms, t.nominal, level)
    pmd = wilson(t.faulty - t.detected, t.faulty, level)
    out: dict[str, Any] = {"trials": {"nominal": t.nominal, "faulty": t.faulty}}
    out["pfa"], out["pmd"] = list(pfa), list(pmd)
    out["fom"] = fom_interval(pfa, pmd, c1, c2) if t.nominal and t.faulty else [math.nan] * 3
    out["correct_isolation_detected"] = list(wilson(t.correct, t.detected, level))
    out["correct_isolation_all"] = list(wilson(t.correct, t.faulty, level))
    out["mean_suspects"] = t.suspects / t.detected if t.detected else math.nan
    out["mean_extra_suspects"] = t.extra / t.detected if t.detected else math.nan
    out["mean_extra_suspects_correct"] = t.extra_correct / t.correct if t.correct else math.nan
    out["isolation_failed"] = list(wilson(t.isolation_failed, t.any_detected, level))
    return out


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


_SEED_RANGE = (-(2**63), 2**63)  # what `jax.random.PRNGKey` accepts


def _count(name: str, value: Any, minimum: int) -> int:
    """`value` as an int >= `minimum` (Python or NumPy integer, not bool), else raise."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer):
        raise TypeError(f"{name} must be an integer; got {value!r} ({type(value).__name__}).")
    if value < minimum:
        raise ValueError(f"{name} must be >= {minimum}; got {value!r}.")
    return int(value)


def _seed(seed: Any) -> int:
    lo, hi = _SEED_RANGE
    if isinstance(seed, bool | np.bool_) or not isinstance(seed, int | np.integer):
        raise TypeError(f"seed must be an integer; got {seed!r} ({type(seed).__name__}).")
    if not lo <= seed < hi:
        raise ValueError(f"seed must lie in [-2**63, 2**63); got {seed!r}.")
    return int(seed)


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
    if not isinstance(model, CompiledModel):
        raise TypeError(f"model must be a built model (Model.build()); got {type(model).__name__}.")
    if not callable(sampler):
        raise TypeError(f"sampler must be callable(keys, index) -> Trials; got {sampler!r}.")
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


# ------------------------------------------------------------------------------ sweeps


def _jsonable(x: Any, where: str) -> Any:
    """`x` as plain JSON values: NumPy / JAX scalars and arrays become Python numbers and
    lists, tuples become lists. Raises TypeError naming `where` for anything else."""
    if x is None or isinstance(x, bool | str):
        return x
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, int | np.integer):
        return int(x)
    if isinstance(x, float | np.floating):
        return float(x)
    if isinstance(x, Mapping):
        out = {}
        for k, v in x.items():
            if not isinstance(k, str):
                raise TypeError(f"{where} has key {k!r} ({type(k).__name__}); keys must be str")
            out[k] = _jsonable(v, f"{where}[{k!r}]")
        return out
    if isinstance(x, list | tuple):
        return [_jsonable(v, f"{where}[{i}]") for i, v in enumerate(x)]
    if isinstance(x, np.ndarray | jax.Array):
        a = np.asarray(x)
        if a.dtype.kind in "biufUO":
            return _jsonable(a.tolist(), where)
    raise TypeError(
        f"{where} is {type(x).__name__} {x!r:.80}, which JSON cannot hold; use numbers, "
        "strings, lists, dicts or numeric arrays"
    )


def _key_form(x: Any) -> Any:
    # Points equal as Python values share a key: 1.0 and -0.0 key as 1 and 0.
    if isinstance(x, float) and x.is_integer() and abs(x) < 2**53:
        return int(x)
    if isinstance(x, dict):
        return {k: _key_form(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_key_form(v) for v in x]
    return x


def _key(point: dict) -> str:
    """The canonical key of a point already made JSON values by `_jsonable`."""
    return json.dumps(_key_form(point), sort_keys=True, separators=(",", ":"))


def _record(line: bytes) -> dict | None:
    """The record a line holds, or None if it is not one."""
    try:
        rec = json.loads(line)
    except (UnicodeDecodeError, json.JSONDecodeError):
        return None
    if isinstance(rec, dict) and isinstance(rec.get("point"), dict) and "result" in rec:
        return rec
    return None


class _Journal:
    """A sweep's JSONL file, safe to share between processes and to kill at any byte.

    Every record is one line written by one `write` and `fsync`ed while holding a lock
    (a POSIX record lock on byte 0 of the side file `<path>.lock`), so under the lock
    the file is complete lines, except a torn last line left by a writer that died: a
    torn line whose JSON is complete lacks only its newline, which is added; any other
    is truncated away (warning once), and its point is evaluated again. A process
    evaluating a point holds a lock on a byte of the side file chosen by the point's
    key, so a second process defers that point instead of evaluating it too. The OS
    releases every lock of a killed process.
    """

    def __init__(self, path: Path):
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        new = not path.exists()
        flags = os.O_RDWR | os.O_CREAT | os.O_APPEND | getattr(os, "O_BINARY", 0)
        self.fd = os.open(path, flags, 0o666)
        self.lock_fd = None
        if fcntl is not None:
            lock_path = path.with_name(path.name + ".lock")
            self.lock_fd = os.open(lock_path, os.O_RDWR | os.O_CREAT, 0o666)
        if new:
            _fsync_dir(path.parent)
        self.offset = 0  # bytes of complete lines read
        self.lines = 0
        self.done: dict[str, dict] = {}
        self.warned = False

    def close(self) -> None:
        os.close(self.fd)
        if self.lock_fd is not None:
            os.close(self.lock_fd)  # releases every lock of this process on the side file

    def _lock(self, start: int, blocking: bool = True) -> bool:
        if self.lock_fd is None:
            return True
        flags = fcntl.LOCK_EX | (0 if blocking else fcntl.LOCK_NB)
        try:
            fcntl.lockf(self.lock_fd, flags, 1, start)
        except OSError as e:
            if blocking or e.errno not in (errno.EACCES, errno.EAGAIN):
                raise
            return False
        return True

    def _unlock(self, start: int) -> None:
        if self.lock_fd is not None:
            fcntl.lockf(self.lock_fd, fcntl.LOCK_UN, 1, start)

    @staticmethod
    def _claim_byte(key: str) -> int:
        return 1 + int.from_bytes(hashlib.blake2b(key.encode(), digest_size=3).digest(), "big")

    def claim(self, key: str, blocking: bool) -> bool:
        """Lock `key` for evaluation; False if another process holds it (non-blocking)."""
        return self._lock(self._claim_byte(key), blocking)

    def release(self, key: str) -> None:
        self._unlock(self._claim_byte(key))

    def sync(self) -> None:
        """Read the lines other processes appended since the last call, under the lock."""
        self._lock(0)
        try:
            self._read()
        finally:
            self._unlock(0)

    def _read(self) -> None:
        size = os.fstat(self.fd).st_size
        if size < self.offset:  # shortened by hand: read it again
            self.offset, self.lines = 0, 0
            self.done.clear()
        data = self._pread(size - self.offset, self.offset)
        end = data.rfind(b"\n") + 1
        for line in data[:end].split(b"\n")[:-1]:
            self.lines += 1
            if not line.strip():
                continue
            rec = _record(line)
            if rec is None:
                raise ValueError(
                    f"{self.path}, line {self.lines}, is not a sweep record "
                    f'{{"point": {{…}}, "result": …}}: {line[:80]!r}. Fix or delete that '
                    "line (the other lines are kept) and run again."
                )
            self.done[_key(rec["point"])] = rec
        self.offset += end
        tail = data[end:]
        if not tail:
            return
        rec = _record(tail)
        if rec is not None:  # complete but for its newline
            self._write(b"\n")
            self.offset += len(tail) + 1
            self.lines += 1
            self.done[_key(rec["point"])] = rec
            return
        os.ftruncate(self.fd, self.offset)
        os.fsync(self.fd)
        if not self.warned:
            self.warned = True
            warnings.warn(
                f"{self.path}: removed a torn last line ({len(tail)} bytes, left by an "
                "interrupted write); its point will be evaluated again.",
                RuntimeWarning,
                stacklevel=4,
            )

    def _pread(self, n: int, offset: int) -> bytes:
        os.lseek(self.fd, offset, os.SEEK_SET)  # writes append whatever the position
        parts = []
        while n > 0 and (part := os.read(self.fd, n)):
            parts.append(part)
            n -= len(part)
        return b"".join(parts)

    def _write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            view = view[os.write(self.fd, view) :]
        os.fsync(self.fd)

    def append(self, key: str, rec: dict) -> dict:
        """Write `rec` unless its point is already in the file; the record on file."""
        line = (json.dumps(rec) + "\n").encode()
        self._lock(0)
        try:
            self._read()
            if key not in self.done:
                self._write(line)
                self.offset += len(line)
                self.lines += 1
                self.done[key] = rec
            return self.done[key]
        finally:
            self._unlock(0)


def _parallel(executor, evaluate, points, first, keys, record, write) -> None:
    """Run `evaluate` on the points of `keys` in `executor`; `write(key, record)` each
    result here as it finishes. On an error the unfinished ones are cancelled."""
    futures = {executor.submit(evaluate, points[first[k]]): k for k in keys}
    try:
        for fut in concurrent.futures.as_completed(futures):
            k = futures[fut]
            write(k, record(first[k], fut.result()))
    finally:
        for fut in futures:
            fut.cancel()


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def sweep(
    points: Iterable[Mapping[str, Any]],
    evaluate: Callable[[Mapping[str, Any]], Mapping[str, Any]],
    path: str | os.PathLike | None = None,
    *,
    progress: bool = True,
    desc: str = "sweep",
    executor: concurrent.futures.Executor | None = None,
) -> list[dict]:
    """Evaluate every point, writing `{"point": …, "result": …}` lines to `path` (JSONL).

    Points already in `path` are not evaluated again, so a sweep that was interrupted
    resumes where it stopped. Returns the records in `points` order, as the file holds
    them (NumPy scalars and arrays become numbers and lists).

    - Each finished point is appended and `fsync`ed at once: a sweep killed at any
      moment keeps every finished point, and a torn last line is repaired on the next
      run (a `RuntimeWarning`; that one point is evaluated again).
    - Points are matched by value: `np.int64(3)`, `3` and `3.0` are one point.
    - A result that JSON cannot hold raises `TypeError` naming the point; the points
      finished before it stay in the file.
    - Processes sweeping into one file share it (a lock on `<path>.lock`): each point is
      evaluated by one of them and written once. (POSIX; without `fcntl`, one process
      per file.)
    - `executor`: a `concurrent.futures.Executor` (a process or thread pool, a Dask
      `Client.get_executor()`, Ray's): the points run there, many at once (`evaluate`
      and the points must pickle for a process or cluster executor); this process
      writes each result as it finishes, so the guarantees above hold. A point that
      raises stops the sweep (the others still running are cancelled; what finished
      is kept).
    """
    if not callable(evaluate):
        raise TypeError(f"evaluate must be callable(point) -> dict; got {evaluate!r}.")
    if path is not None and not isinstance(path, str | os.PathLike):
        raise TypeError(f"path must be a file path or None; got {path!r}.")
    if not isinstance(progress, bool):
        raise TypeError(f"progress must be True or False; got {progress!r}.")
    if not isinstance(desc, str):
        raise TypeError(f"desc must be a str; got {desc!r}.")
    if isinstance(points, Mapping | str) or not isinstance(points, Iterable):
        raise TypeError(f"points must be an iterable of dicts; got {type(points).__name__}.")
    points = list(points)
    canon, first = [], {}
    for i, p in enumerate(points):
        if not isinstance(p, Mapping):
            raise TypeError(f"sweep: points[{i}] must be a dict; got {type(p).__name__}.")
        try:
            c = _jsonable(p, f"points[{i}]")
        except TypeError as e:
            raise TypeError(f"sweep: {e}.") from None
        canon.append(c)
        first.setdefault(_key(c), i)
    keys = [_key(c) for c in canon]

    if executor is not None and not isinstance(executor, concurrent.futures.Executor):
        raise TypeError(
            f"executor must be a concurrent.futures.Executor or None; got {executor!r}."
        )

    def evaluated(i: int) -> dict:
        return record(i, evaluate(points[i]))

    def record(i: int, out) -> dict:
        if not isinstance(out, Mapping):
            raise TypeError(
                f"sweep: evaluate({canon[i]}) returned {type(out).__name__}, not a dict; "
                "the point was not written."
            )
        try:
            result = _jsonable(out, "result")
        except TypeError as e:
            kept = f"; the points finished before it are kept in {path}" if path else ""
            raise TypeError(
                f"sweep: the result of point {canon[i]} cannot be written: {e}. The point "
                f"was not written{kept}."
            ) from None
        return {"point": canon[i], "result": result}

    bar = Progress(len(first), desc, progress)
    if path is None:
        done = {}
        if executor is not None:
            _parallel(executor, evaluate, points, first, list(first), record, done.__setitem__)
            bar.update(len(first))
        for k, i in first.items():
            if k not in done:
                done[k] = evaluated(i)
                bar.update()
        return [done[k] for k in keys]
    journal = _Journal(Path(path))
    try:
        journal.sync()
        bar.done = sum(k in journal.done for k in first)
        todo = [k for k in first if k not in journal.done]
        deferred = []
        if executor is not None:
            mine = [k for k in todo if journal.claim(k, False)]
            deferred = [k for k in todo if k not in set(mine)]  # another process has them

            def write(k, rec):
                try:
                    journal.append(k, rec)
                finally:
                    journal.release(k)
                bar.update()

            try:
                _parallel(executor, evaluate, points, first, mine, record, write)
            finally:
                for k in mine:
                    if k not in journal.done:
                        journal.release(k)
            todo = []
        for blocking, queue in ((False, todo), (True, deferred)):
            for k in queue:
                if not journal.claim(k, blocking):
                    deferred.append(k)  # another process is evaluating it
                    continue
                try:
                    journal.sync()
                    if k not in journal.done:
                        journal.append(k, evaluated(first[k]))
                finally:
                    journal.release(k)
                bar.update()
        return [journal.done[k] for k in keys]
    finally:
        journal.close()
