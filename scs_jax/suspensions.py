"""Suspension masks: which objects each isolation candidate switches off.

A mask is one bool per object (components first, then sensors, as in
`CompiledModel.object_names`). Candidates are built here, in Python, once per call;
the engine evaluates all of them at once under vmap.
"""

from __future__ import annotations

import functools
import itertools
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from jax import Array

from .model import CompiledModel

__all__ = ["candidate_masks", "minimal", "suspect_names"]


def candidate_masks(
    model: CompiledModel, candidates: str | Sequence[str | Sequence[str]] = "singles"
) -> tuple[tuple[str, ...], np.ndarray]:
    """Names and masks [n_candidates, n_objects] of the isolation candidates (cached:
    they depend only on the model's names and groups). See `_candidate_masks`."""
    key = candidates if isinstance(candidates, str) else _entries_key(candidates)
    names, masks = _cached(
        model.component_names, model.sensor_names, model.group_names, model.group_members, key
    )
    return names, masks.copy()


def _entries_key(candidates) -> tuple:
    try:
        return tuple(c if isinstance(c, str) else tuple(c) for c in candidates)
    except TypeError:
        raise ValueError(
            f"candidates must be 'singles', 'pairs' or a list of names; got {candidates!r}."
        ) from None


@functools.lru_cache(maxsize=32)
def _cached(components, sensors, group_names, group_members, key):
    return _candidate_masks(_Names(components, sensors, group_names, group_members), key)


class _Names(NamedTuple):
    component_names: tuple[str, ...]
    sensor_names: tuple[str, ...]
    group_names: tuple[str, ...]
    group_members: tuple[tuple[int, ...], ...]

    @property
    def object_names(self):
        return self.component_names + self.sensor_names

    @property
    def candidate_names(self):
        return self.object_names + self.group_names

    @property
    def n_objects(self):
        return len(self.object_names)

    object_index = CompiledModel.object_index


def _candidate_masks(
    model: CompiledModel, candidates: str | Sequence[str | Sequence[str]] = "singles"
) -> tuple[tuple[str, ...], np.ndarray]:
    """Names and masks [n_candidates, n_objects] of the isolation candidates.

    candidates:
        "singles": every component, every sensor, every group (the thesis's set).
        "pairs": the singles plus every pair of distinct objects (simultaneous faults),
            named "a+b".
        a sequence: each entry a candidate name, or a tuple of names suspended together.
    """
    if isinstance(candidates, str):
        if candidates not in ("singles", "pairs"):
            raise ValueError(
                f"candidates must be 'singles', 'pairs' or a list of names; got {candidates!r}."
            )
        entries: list[tuple[str, ...]] = [(n,) for n in model.candidate_names]
        if candidates == "pairs":
            entries += list(itertools.combinations(model.object_names, 2))
    else:
        entries = [(c,) if isinstance(c, str) else tuple(c) for c in candidates]
        if not entries:
            raise ValueError("candidates is empty: name at least one object or group.")
    masks = np.zeros((len(entries), model.n_objects), dtype=bool)
    for i, entry in enumerate(entries):
        for name in entry:
            masks[i, list(model.object_index(name))] = True
    return tuple("+".join(e) for e in entries), masks


def minimal(model: CompiledModel, diagnosis, candidates="singles"):
    """The diagnosis with only minimal suspects: a suspect whose suspension covers
    another suspect's (a pair "a+b" when "a" alone is consistent; a group when one of
    its members is) is dropped. `candidates`: what the diagnosis was run with.

    Minimal diagnoses (de Kleer): every superset of a consistent suspension is
    consistent too, so supersets add no information about which objects to suspect.
    Returns a copy; `isolated` is unchanged (a minimal suspect remains).
    """
    import equinox as eqx
    import jax.numpy as jnp

    names, masks = candidate_masks(model, candidates)
    if tuple(names) != tuple(diagnosis.candidate_names):
        raise ValueError(
            "minimal: the diagnosis's candidates differ from candidate_masks(model, "
            f"{candidates!r}); pass the candidates it was run with."
        )
    # covers[i, j]: candidate i suspends every object j does, and more.
    inside = ~np.any(masks[None, :, :] & ~masks[:, None, :], axis=2)
    covers = inside & (masks.sum(axis=1)[:, None] > masks.sum(axis=1)[None, :])
    sus = np.asarray(diagnosis.suspects)
    redundant = (sus.astype(np.int32) @ covers.T.astype(np.int32)) > 0
    return eqx.tree_at(lambda d: d.suspects, diagnosis, jnp.asarray(sus & ~redundant))


def suspect_names(suspects: Array, names: Sequence[str], trial: int) -> list[str]:
    """Names of the suspects of one trial: `names[k]` where `suspects[trial, k]`.

    suspects: [B, n] bool; names: [n]; trial: an int in [-B, B) (IndexError outside the
    batch, naming its size).
    """
    n = suspects.shape[0]
    if not isinstance(trial, int | np.integer) or not -n <= trial < n:
        raise IndexError(f"trial {trial!r} is outside this batch of {n} trials.")
    row = np.asarray(suspects[int(trial)])
    return [name for name, s in zip(names, row, strict=True) if s]
