"""Persistence rules: `PerStep`, `MofN`, `Consecutive`, each turning a flag sequence
[..., T] into the steps at which it fires; `rule` reads one from a name ("3-of-5");
`first_step`."""

from __future__ import annotations

import dataclasses
import re

import numpy as np


def _int(name: str, value, minimum: int = 1) -> int:
    integer = isinstance(value, int | np.integer) and not isinstance(value, bool | np.bool_)
    if not integer or value < minimum:
        raise ValueError(f"{name} must be an int >= {minimum}; got {value!r}")
    return int(value)


def _flags(flags) -> np.ndarray:
    f = np.asarray(flags)
    if f.dtype != np.bool_ or f.ndim < 1:
        raise ValueError(
            f"flags must be a bool array [..., T] with time last; got shape {f.shape} {f.dtype}"
        )
    return f


def _at_least(flags, m: int, n: int) -> np.ndarray:
    """Whether >= m of the flags t-n+1 … t are set, by differences of a cumulative sum."""
    f = _flags(flags)
    s = np.cumsum(f, axis=-1, dtype=np.int64)
    s = np.concatenate([np.zeros(f.shape[:-1] + (n,), np.int64), s], axis=-1)
    return s[..., n:] - s[..., :-n] >= m


@dataclasses.dataclass(frozen=True)
class PerStep:
    """Fires at step t when the flag at t is set."""

    @property
    def name(self) -> str:
        return "per-step"

    @property
    def length(self) -> int:
        return 1

    def apply(self, flags) -> np.ndarray:
        """flags [..., T] bool -> fires [..., T] bool."""
        return _flags(flags).copy()


@dataclasses.dataclass(frozen=True)
class MofN:
    """Fires at step t when at least `m` of the flags t-n+1 … t are set (1 <= m <= n)."""

    m: int
    n: int

    def __post_init__(self):
        object.__setattr__(self, "m", _int("MofN m", self.m))
        object.__setattr__(self, "n", _int("MofN n", self.n))
        if self.m > self.n:
            raise ValueError(
                f"MofN m must be <= n (m of the last n steps); got m={self.m}, n={self.n}: "
                "lower m or widen n"
            )

    @property
    def name(self) -> str:
        return f"{self.m}-of-{self.n}"

    @property
    def length(self) -> int:
        return self.n

    def apply(self, flags) -> np.ndarray:
        """flags [..., T] bool -> fires [..., T] bool."""
        return _at_least(flags, self.m, self.n)


@dataclasses.dataclass(frozen=True)
class Consecutive:
    """Fires at step t when the flags t-k+1 … t are all set (MofN(k, k))."""

    k: int

    def __post_init__(self):
        object.__setattr__(self, "k", _int("Consecutive k", self.k))

    @property
    def name(self) -> str:
        return f"{self.k}-consecutive"

    @property
    def length(self) -> int:
        return self.k

    def apply(self, flags) -> np.ndarray:
        """flags [..., T] bool -> fires [..., T] bool."""
        return _at_least(flags, self.k, self.k)


Rule = PerStep | MofN | Consecutive
"""A persistence rule: `PerStep`, `MofN` or `Consecutive` (what `rule` returns)."""

_M_OF_N = re.compile(r"(\d+)(?:-of-|/)(\d+)")
_CONSECUTIVE = re.compile(r"(\d+)-consecutive")


def rule(spec: Rule | str | None) -> Rule:
    """A rule from a rule, None (PerStep), or "per-step", "3-of-5", "3/5", "3-consecutive"."""
    if isinstance(spec, PerStep | MofN | Consecutive):
        return spec
    if spec is None:
        return PerStep()
    if isinstance(spec, str):
        if spec == "per-step":
            return PerStep()
        if match := _M_OF_N.fullmatch(spec):
            return MofN(int(match[1]), int(match[2]))
        if match := _CONSECUTIVE.fullmatch(spec):
            return Consecutive(int(match[1]))
    raise ValueError(
        f"rule must be a PerStep, MofN or Consecutive, None, or one of 'per-step', "
        f"'M-of-N', 'M/N', 'K-consecutive' (e.g. '3-of-5'); got {spec!r}"
    )


def first_step(flags) -> np.ndarray:
    """flags [..., T] bool -> [...] int64: the first step where set, -1 where never."""
    f = _flags(flags)
    if f.shape[-1] == 0:
        return np.full(f.shape[:-1], -1, np.int64)
    return np.where(f.any(axis=-1), f.argmax(axis=-1), -1).astype(np.int64)
