"""Resumable sweeps: one JSON line per finished point, finished points skipped when rerun."""

from __future__ import annotations

import concurrent.futures
import errno
import hashlib
import json
import os
import warnings
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

import jax
import numpy as np

from ._run import Progress

try:
    import fcntl
except ImportError:  # not POSIX: sweeps take no lock
    fcntl = None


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
