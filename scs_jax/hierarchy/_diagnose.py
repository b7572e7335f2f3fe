"""`diagnose_hierarchy`: the top model, then the suspected subsystems' insides, batched;
the combination over paths (the package docstring, steps 1-4)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import equinox as eqx
import jax
import numpy as np
from jax import Array

from ..diagnosis import Diagnosis, diagnose
from ..modes import OnePass
from ..suspensions import suspect_names
from ._declare import CompiledHierarchy
from ._tables import _SEP, _WHOLE

_SUB_BLOCK = 256  # trials per sub-model isolation block, and the least padded batch


class HierarchicalDiagnosis(eqx.Module):
    """Result of `diagnose_hierarchy` (arrays lead with the batch axis B).

    detected [B]: the top model detects.
    suspects [B, n_paths]: see the module docstring; named by `path_names`.
    isolated [B]: at least one suspect.
    candidates_evaluated [B] int: suspension masks evaluated for that trial.
    descended [B, n_subsystems]: where each sub-model was diagnosed.
    top: the top model's Diagnosis [B] (its candidates: `CompiledHierarchy.entries[0]`).
    subs: {subsystem: its sub-model's Diagnosis on the rows `flatnonzero(descended[:, j])`,
        in order, or None where no trial descended}.
    """

    detected: Array
    suspects: Array
    isolated: Array
    candidates_evaluated: Array
    descended: Array
    top: Diagnosis
    subs: dict[str, Diagnosis | None]
    path_names: tuple[str, ...] = eqx.field(static=True)
    subsystem_names: tuple[str, ...] = eqx.field(static=True)

    def suspect_names(self, trial: int) -> list[str]:
        """Path names of the suspects of one trial (IndexError outside the batch)."""
        return suspect_names(self.suspects, self.path_names, trial)


def _split(value, h: CompiledHierarchy) -> list:
    """A {path: v} mapping split into one mapping per level ("sub/x" -> level sub, "x")."""
    out = [{} for _ in h.levels]
    for key, v in value.items():
        head, _, rest = str(key).partition(_SEP)
        if rest and head in h.subsystem_names:
            out[1 + h.subsystem_names.index(head)][rest] = v
        else:
            out[0][key] = v
    return out


def _level_ok(diag: Diagnosis, image: np.ndarray) -> np.ndarray:
    """[rows, n_paths]: the level has no complaint against each path on each row."""
    suspects = np.asarray(diag.suspects)[:, np.maximum(image, 0)]
    ok = np.where(image >= 0, suspects, image == _WHOLE)
    return ok | ~np.asarray(diag.detected)[:, None]


def diagnose_hierarchy(
    h: CompiledHierarchy,
    readings: Array,
    *,
    pfa: float | Mapping[str, float] = 0.01,
    descend: str = "suspect",
    params: Mapping[str, Mapping[str, Any]] | None = None,
    **kwargs: Any,
) -> HierarchicalDiagnosis:
    """Diagnose the top model, then each suspected subsystem's inside (module docstring).

    Args:
        h: a built hierarchy (`Hierarchy(...).build()`).
        readings: [B, n_sensors] in `h.sensor_names` order; NaN = missing.
        pfa: one P(FA) for every node test of every level, or {node path: pfa}
            ("flow", "pump/speed"); unnamed nodes 0.01.
        descend: "suspect" (default): descend into a subsystem on every trial where it
            is a top-level suspect; "isolated": only where no other top-level suspect
            suspends a component (the thesis's rule).
        params: per-trial component fields {component path: {field: [B, ...]}}.
        **kwargs: `mode`, `method`, `chunk`, `compact`, `devices` for `scs_jax.diagnose`.
    """
    if not isinstance(h, CompiledHierarchy):
        raise ValueError(f"h must be a built hierarchy (Hierarchy(...).build()); got {type(h)}.")
    if descend not in ("suspect", "isolated"):
        raise ValueError(f"descend must be 'suspect' or 'isolated'; got {descend!r}.")
    bad = sorted(set(kwargs) & {"test", "candidates", "pfa"})
    if bad:
        raise ValueError(
            f"diagnose_hierarchy sets {bad[0]!r} itself (chi-square tests, 'singles' "
            "candidates at every level): leave it out."
        )
    readings = np.asarray(readings)
    if readings.ndim != 2 or readings.shape[1] != h.n_sensors:
        raise ValueError(
            f"readings must have shape [batch, n_sensors={h.n_sensors}] (h.sensor_names: "
            f"top sensors, then 'subsystem/sensor'); got {readings.shape}."
        )
    if isinstance(pfa, Mapping):
        pfas = _split(pfa, h)
    elif np.ndim(pfa) == 0:
        pfas = [pfa] * len(h.levels)
    else:
        raise ValueError(
            f"pfa must be a scalar or a {{node path: pfa}} mapping; got shape {np.shape(pfa)}."
        )
    params = _split(params or {}, h)
    for (k, p), level in zip(enumerate(params), h.levels, strict=True):
        unknown = [c for c in p if c not in level.component_names]
        if unknown:
            where = "the top model" if k == 0 else f"subsystem {h.subsystem_names[k - 1]!r}"
            raise ValueError(
                f"params names unknown component {unknown[0]!r} of {where}; name sub-model "
                f"components as 'subsystem{_SEP}component'."
            )

    top = diagnose(
        h.top,
        readings[:, list(h.columns[0])],
        pfa=pfas[0],
        candidates=h.entries[0],
        params=params[0],
        **kwargs,
    )
    detected = np.asarray(top.detected)
    owner = np.asarray(h.owner)
    top_suspects = np.asarray(top.suspects)
    own = [h.entries[0].index((name,)) for name in h.subsystem_names]
    descended = top_suspects[:, own].copy()  # [B, n_subsystems]
    if descend == "isolated":
        for j, rivals in enumerate(h.rivals):
            if rivals:
                descended[:, j] &= ~top_suspects[:, list(rivals)].any(axis=1)
    subs: dict[str, Diagnosis | None] = dict.fromkeys(h.subsystem_names)
    for members, fields in h.alike:
        buckets: list[tuple[Any, list[int]]] = []  # members with equal pfa share a call
        for j in members:
            if descended[:, j].any():
                same = next((b for b in buckets if b[0] == pfas[j + 1]), None)
                if same is None:
                    buckets.append((pfas[j + 1], [j]))
                else:
                    same[1].append(j)
        for pfa_j, js in buckets:
            rows = [np.flatnonzero(descended[:, j]) for j in js]
            found = _diagnose_alike(h, js, rows, fields, readings, params, pfa_j, kwargs)
            subs.update((h.subsystem_names[j], d) for j, d in zip(js, found, strict=True))

    image = [np.asarray(im) for im in h.image]
    # A sub-model's own paths need it to have run and detected (else the subsystem stays).
    ok = detected[:, None] & _level_ok(top, image[0]) & (owner < 0)
    evaluated = detected * len(h.entries[0])
    confirmed = np.zeros_like(descended)  # the sub-model ran and detected
    for j, name in enumerate(h.subsystem_names):
        d = subs[name]
        if d is None:
            continue
        rows = np.flatnonzero(descended[:, j])
        sub_detected = np.asarray(d.detected)
        confirmed[rows, j] = sub_detected
        mine = (owner == j)[None, :]
        ok[rows] = np.where(mine, detected[rows, None] & sub_detected[:, None], ok[rows])
        ok[rows] &= _level_ok(d, image[j + 1])
        evaluated[rows] += sub_detected * len(h.entries[j + 1])
    suspects = ok
    for j in range(len(h.subsystem_names)):
        inner = image[j + 1] >= 0  # paths the sub-model itself can confirm
        replaced = confirmed[:, j] & suspects[:, inner].any(axis=1)
        suspects[:, h.own_path[j]] &= ~replaced
    return HierarchicalDiagnosis(
        detected=detected,
        suspects=suspects,
        isolated=suspects.any(axis=1),
        candidates_evaluated=evaluated,
        descended=descended,
        top=top,
        subs=subs,
        path_names=h.path_names,
        subsystem_names=h.subsystem_names,
    )


def _diagnose_alike(h, js, rows, fields, readings, params, pfa, kwargs) -> list[Diagnosis]:
    """Sub-models `js` (alike) on their descended `rows`, as one diagnose call of the
    first one: rows stacked, each row carrying its own sub-model's differing fields
    (and the user's params) as per-trial params; padded to a power of two of at least
    `_SUB_BLOCK` rows (few batch shapes, so few compilations), isolated in blocks of
    `_SUB_BLOCK` (the engine's default block, 4096 trials for a small model, would make
    a few gathered rows costly). Split back per sub-model."""
    model = h.levels[js[0] + 1]
    x = np.concatenate(
        [readings[r][:, list(h.columns[j + 1])] for j, r in zip(js, rows, strict=True)]
    )
    wanted = set(fields) | {
        (model.component_names.index(c), f)
        for j in js
        for c, fs in params[j + 1].items()
        for f in fs
    }
    p: dict[str, dict[str, np.ndarray]] = {}
    for i, f in sorted(wanted):
        comp = model.component_names[i]
        parts = []
        for j, r in zip(js, rows, strict=True):
            given = params[j + 1].get(comp, {})
            if f in given:
                parts.append(np.asarray(given[f])[r])
            else:
                value = np.asarray(getattr(h.levels[j + 1].components[i], f))
                parts.append(np.broadcast_to(value, (r.size, *value.shape)))
        p.setdefault(comp, {})[f] = np.concatenate(parts)
    n = x.shape[0]
    size = max(_SUB_BLOCK, 1 << (n - 1).bit_length())
    pad = np.concatenate([np.arange(n), np.full(size - n, n - 1)])
    x, p = x[pad], jax.tree.map(lambda a: a[pad], p)
    mode = kwargs.get("mode", "one_pass")
    one_pass = mode in (None, "one_pass") or isinstance(mode, OnePass)
    kw = ({"chunk": _SUB_BLOCK} if one_pass else {}) | kwargs
    d = diagnose(model, x, pfa=pfa, candidates=h.entries[js[0] + 1], params=p, **kw)
    d = jax.tree.map(np.asarray, d)
    bounds = np.cumsum([0] + [r.size for r in rows])
    return [
        jax.tree.map(lambda a, lo=lo, hi=hi: a[lo:hi], d)
        for lo, hi in zip(bounds[:-1], bounds[1:], strict=True)
    ]
