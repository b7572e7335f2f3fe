"""Tables a `CompiledHierarchy` carries, derived at build: the paths and their images
at every level, the top-level rivals of each subsystem, and the alike sub-models (one
diagnose call for several)."""

from __future__ import annotations

import equinox as eqx
import jax
import numpy as np

from ..model import CompiledModel
from ..suspensions import candidate_masks

_NONE, _WHOLE = -1, -2  # a path's image at a level: no object of it / the whole level
_SEP = "/"


def _differing(a: CompiledModel, b: CompiledModel) -> set[tuple[int, str]] | None:
    """The (component, field) params in which b differs from a, or None when b differs
    otherwise (structure, names, σ, or a field that is not a per-trial parameter)."""
    if jax.tree.structure(a) != jax.tree.structure(b):
        return None
    fields = [
        (i, f)
        for i, names in enumerate(a.param_fields)
        for f in names
        if not np.array_equal(getattr(a.components[i], f), getattr(b.components[i], f))
    ]
    swapped = a
    if fields:
        swapped = eqx.tree_at(
            lambda m: [getattr(m.components[i], f) for i, f in fields],
            a,
            [getattr(b.components[i], f) for i, f in fields],
        )
    pairs = zip(jax.tree.leaves(swapped), jax.tree.leaves(b), strict=True)
    if all(np.shape(x) == np.shape(y) and np.array_equal(x, y) for x, y in pairs):
        return set(fields)
    return None


def _alike(subs, entries):
    groups: list[tuple[list[int], set]] = []
    for j, m in enumerate(subs):
        for members, fields in groups:
            diff = _differing(subs[members[0]], m)
            if diff is not None and entries[j] == entries[members[0]]:
                members.append(j)
                fields |= diff
                break
        else:
            groups.append(([j], set()))
    return tuple((tuple(m), tuple(sorted(f))) for m, f in groups)


def _suspends_component(top: CompiledModel, entry: tuple[str, ...], other_than: str) -> bool:
    """Whether a top-level candidate suspends some component other than `other_than`."""
    n_comp = len(top.component_names)
    return any(
        i < n_comp and top.component_names[i] != other_than
        for m in entry
        for i in top.object_index(m)
    )


def _paths(levels, names, shared):
    """Path names, their owners (-1 top, j sub-model j), each level's candidate entries,
    and each path's image per level."""
    top = levels[0]
    cands = [list(candidate_masks(m, "singles")[0]) for m in levels]
    masks = [list(candidate_masks(m, "singles")[1]) for m in levels]
    entries = [[(c,) for c in cs] for cs in cands]
    index = [{frozenset(np.flatnonzero(mk)): e for e, mk in enumerate(ms)} for ms in masks]
    to_sub = [{p: s for s, p in sh} for sh in shared]  # parent sensor -> sub sensor
    to_top = [dict(sh) for sh in shared]

    def entry_of(level: int, objects: set[int]) -> int:
        if not objects:
            return _NONE
        key = frozenset(objects)
        if key not in index[level]:
            model = levels[level]
            entries[level].append(tuple(model.object_names[i] for i in sorted(objects)))
            index[level][key] = len(entries[level]) - 1
        return index[level][key]

    paths, owner, images = [], [], []  # images: per path, {level: objects or _WHOLE}
    for c, mk in zip(cands[0], masks[0], strict=True):
        objs = {top.object_names[i] for i in np.flatnonzero(mk)}
        img = {0: set(np.flatnonzero(mk))}
        for j, sub in enumerate(levels[1:]):
            if names[j] in objs:
                img[j + 1] = _WHOLE
            else:
                img[j + 1] = {sub.object_names.index(to_sub[j][o]) for o in objs if o in to_sub[j]}
        paths.append(c)
        owner.append(-1)
        images.append(img)
    for j, sub in enumerate(levels[1:]):
        n_comp = len(sub.component_names)
        for c, mk in zip(cands[j + 1], masks[j + 1], strict=True):
            objs = [sub.object_names[i] for i in np.flatnonzero(mk)]
            parents = {to_top[j][o] for o in objs if o in to_top[j]}
            if len(objs) == 1 and parents:
                continue  # a shared sensor: the parent sensor's path
            top_objs = {top.object_names.index(p) for p in parents}
            if any(i < n_comp for i in np.flatnonzero(mk)):
                top_objs.add(top.object_names.index(names[j]))
            img = {0: top_objs, j + 1: set(np.flatnonzero(mk))}
            for k, other in enumerate(levels[1:]):
                if k != j:
                    img[k + 1] = {
                        other.object_names.index(to_sub[k][p]) for p in parents if p in to_sub[k]
                    }
            paths.append(f"{names[j]}{_SEP}{c}")
            owner.append(j)
            images.append(img)
    if len(set(paths)) != len(paths):
        dup = next(p for p in paths if paths.count(p) > 1)
        raise ValueError(
            f"Path {dup!r} names both a top-level object and a sub-model object: rename one "
            f"(sub-model objects are reported as 'subsystem{_SEP}name')."
        )
    image = tuple(
        tuple(
            img[level] if isinstance(img[level], int) else entry_of(level, img[level])
            for img in images
        )
        for level in range(len(levels))
    )
    return tuple(paths), tuple(owner), tuple(tuple(e) for e in entries), image
