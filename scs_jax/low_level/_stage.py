"""Low-level checks of redundant sensor sets before SCS (thesis §3.1.2, Fig. 9).

The stage on a whole model (its use is in the package's docstring, `scs_jax.low_level`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from ..diagnosis import Diagnosis, diagnose
from ..model import CompiledModel, Model, Sensor, groups_of, sensors_of
from ..suspensions import suspect_names
from ._redundant import LowLevel, _check_scalar_pfa, redundant_check

__all__ = ["LowLevelStage", "StagedDiagnosis"]


class StagedDiagnosis(eqx.Module):
    """Result of `LowLevelStage.diagnose`, over the full model's single candidates.

    detected [B]: some set's check rejects, or SCS on the reduced model detects.
    suspects [B, n_candidates]: see the module docstring; named by `candidate_names`.
    isolated [B]: at least one suspect.
    low_level: {set name: LowLevel}, [B] fields (`isolated` indexes the set's sensors).
    scs: the reduced model's Diagnosis, [B] rows (its candidates are the reduced model's).
    scs_sigma [B, n_sets]: σ of each fused sensor in the SCS run of that trial.
    """

    detected: Array
    suspects: Array
    isolated: Array
    low_level: dict[str, LowLevel]
    scs: Diagnosis
    scs_sigma: Array
    candidate_names: tuple[str, ...] = eqx.field(static=True)
    set_names: tuple[str, ...] = eqx.field(static=True)

    def suspect_names(self, trial: int) -> list[str]:
        """Names of the suspects of one trial (IndexError outside the batch)."""
        return suspect_names(self.suspects, self.candidate_names, trial)


def _fused_sigma(sigma: np.ndarray) -> float:
    return float(1.0 / math.sqrt(np.sum(1.0 / np.asarray(sigma, dtype=float) ** 2)))


def _check_sets(model: CompiledModel, sets) -> dict[str, tuple[str, ...]]:
    if not isinstance(sets, Mapping) or not sets:
        raise ValueError(
            f"sets must be a non-empty {{set name: (sensor names, ...)}} mapping; got {sets!r}."
        )
    taken = set(model.candidate_names)
    owner: dict[str, str] = {}
    out = {}
    for name, members in sets.items():
        if not isinstance(name, str) or not name:
            raise ValueError(f"Set name {name!r}: set names must be non-empty strings.")
        if name in taken:
            raise ValueError(
                f"Set name {name!r} is already a component, sensor or group of the model; the "
                "reduced model's sensor takes the set's name: rename the set."
            )
        if isinstance(members, str) or not isinstance(members, Sequence):
            raise ValueError(
                f"Set {name!r}: give a tuple of sensor names, e.g. ('a1', 'a2'); got {members!r}."
            )
        members = tuple(members)
        if len(members) < 2:
            raise ValueError(
                f"Set {name!r} holds {len(members)} sensor(s) {members}: a redundant set needs at "
                "least 2 sensors of one quantity."
            )
        for s in members:
            if s not in model.sensor_names:
                raise ValueError(
                    f"Set {name!r} names unknown sensor {s!r}; the model's sensors are "
                    f"{list(model.sensor_names)}."
                )
            if s in owner:
                which = "twice" if owner[s] == name else f"in sets {owner[s]!r} and {name!r}"
                raise ValueError(f"Sensor {s!r} is {which}: sets must be disjoint.")
            owner[s] = name
            sigma = float(model.sensor_sigma[model.sensor_names.index(s)])
            if not sigma > 0:
                raise ValueError(
                    f"Set {name!r}: sensor {s!r} has sigma {sigma} (an exact reading); the "
                    "parity check of a set needs sigma > 0."
                )
        nodes = [model.sensor_node[model.sensor_names.index(s)] for s in members]
        if len(set(nodes)) > 1:
            j = next(i for i, v in enumerate(nodes) if v != nodes[0])
            raise ValueError(
                f"Set {name!r} mixes nodes: {members[0]!r} is at node "
                f"{model.node_names[nodes[0]]!r} but {members[j]!r} at "
                f"{model.node_names[nodes[j]]!r}; a redundant set measures one quantity at one "
                "node."
            )
        taken.add(name)
        out[name] = members
    for g, idx in zip(model.group_names, model.group_members, strict=True):
        names = {model.object_names[i] for i in idx}
        for name, members in out.items():
            inside = [s for s in members if s in names]
            if inside and len(inside) < len(members):
                raise ValueError(
                    f"Group {g!r} holds {inside} but not all of set {name!r} {members}: the "
                    "reduced model reads the set as one sensor; put the whole set in the group "
                    "or none of it."
                )
    return out


class LowLevelStage:
    """Fig. 9 on a model: redundant-set checks, then SCS on the reduced model.

    Args:
        model: a built model (`Model(...).build()`).
        sets: {set name: (sensor names, ...)}: each ≥ 2 sensors of `model`, all at one
            node, σ > 0; sets disjoint; a set name is new to the model (the reduced
            model's sensor is named after it).
        pfa: scalar in (0, 1), P(FA) of every set's chi-square test (Eq. 2.13).
        isolate_pfa: scalar in (0, 1), P(FA) at which the rest of a set must pass for a
            sensor to be isolated (default `pfa`); see `low_level.redundant_check`.

    Attributes: `model`, `sets` (name -> sensor names), `reduced` (the reduced built
    model: set k's sensor has σ = 1/sqrt(Σ 1/σ_i²) of the whole set), `set_sigma`
    (name -> [m] σ of the set's sensors), `pfa`, `isolate_pfa`. Built on the host; raises
    ValueError naming the set and sensor at fault.
    """

    def __init__(self, model: CompiledModel, sets, *, pfa: float, isolate_pfa=None):
        if not isinstance(model, CompiledModel):
            raise ValueError(
                f"model must be a built model (Model(...).build()); got {type(model)}."
            )
        _check_scalar_pfa(pfa, "pfa")
        if isolate_pfa is not None:
            _check_scalar_pfa(isolate_pfa, "isolate_pfa")
        self.model = model
        self.sets = _check_sets(model, sets)
        self.pfa, self.isolate_pfa = pfa, isolate_pfa
        sigma = np.asarray(model.sensor_sigma, dtype=float)
        index = {s: i for i, s in enumerate(model.sensor_names)}
        self._cols = {k: np.array([index[s] for s in v]) for k, v in self.sets.items()}
        self._splits = np.cumsum([len(v) for v in self.sets.values()])[:-1]
        self.set_sigma = {k: sigma[c] for k, c in self._cols.items()}
        set_of = {s: k for k, v in self.sets.items() for s in v}

        # Reduced sensors in the full model's order, a set at its first sensor's place.
        sensors, source = [], []  # source: full column (int) or set name
        for i, s in enumerate(sensors_of(model)):
            k = set_of.get(s.name)
            if k is None:
                sensors.append(s)
                source.append(i)
            elif s.name == self.sets[k][0]:
                sensors.append(Sensor(k, s.node, _fused_sigma(self.set_sigma[k])))
                source.append(k)
        groups = groups_of(model, {s: (k,) for s, k in set_of.items()})
        self.reduced = Model(model.components, sensors, groups, nodes=model.node_names).build()
        self._plain_red = np.array([j for j, c in enumerate(source) if not isinstance(c, str)])
        self._plain_full = np.array([c for c in source if not isinstance(c, str)])
        self._set_red = {c: j for j, c in enumerate(source) if isinstance(c, str)}

        # Reduced candidate -> full candidates: a set's sensor -> all its sensors.
        full = {c: j for j, c in enumerate(model.candidate_names)}
        self._map = np.zeros((len(self.reduced.candidate_names), len(full)), dtype=bool)
        for j, c in enumerate(self.reduced.candidate_names):
            for f in self.sets.get(c, (c,)):
                self._map[j, full[f]] = True
        self._cand = {k: np.array([full[s] for s in v]) for k, v in self.sets.items()}

    def __repr__(self) -> str:
        sets = ", ".join(f"{k}={list(v)}" for k, v in self.sets.items())
        return f"LowLevelStage({sets}; pfa={self.pfa}, reduced={self.reduced!r})"

    def diagnose(self, readings, **diagnose_kwargs) -> StagedDiagnosis:
        """Low-level checks, then `scs_jax.diagnose` on the reduced model; combined.

        Args:
            readings: [B, model.n_sensors] in the full model's sensor order; NaN = missing.
                Their dtype (float32 or float64) sets the computation's.
            **diagnose_kwargs: passed to `scs_jax.diagnose` on the reduced model (`pfa`
                there is SCS's node P(FA)); `candidates` may only be "singles".

        Returns a `StagedDiagnosis` (see the module docstring for the combination and for
        the per-trial σ of the fused sensors).
        """
        if diagnose_kwargs.get("candidates", "singles") != "singles":
            raise ValueError(
                "LowLevelStage.diagnose isolates among single candidates only; got "
                f"candidates={diagnose_kwargs['candidates']!r}."
            )
        diagnose_kwargs.pop("candidates", None)
        x = jnp.asarray(readings)
        if not jnp.issubdtype(x.dtype, jnp.floating):
            x = x.astype(float)
        n_full = self.model.n_sensors
        if x.ndim != 2 or x.shape[1] != n_full or x.shape[0] == 0:
            raise ValueError(
                f"readings must have shape [batch >= 1, n_sensors={n_full}] of the full model "
                f"(sensors {list(self.model.sensor_names)[:4]}…); got {x.shape}."
            )
        z = np.asarray(x)
        batch, dtype = z.shape[0], z.dtype

        low, remain = {}, {}
        out = np.empty((batch, self.reduced.n_sensors), dtype=dtype)
        out[:, self._plain_red] = z[:, self._plain_full]
        for k, cols in self._cols.items():
            ll = redundant_check(
                x[:, cols],
                jnp.asarray(self.set_sigma[k], dtype),
                self.pfa,
                isolate_pfa=self.isolate_pfa,
            )
            low[k] = ll
            out[:, self._set_red[k]] = np.asarray(ll.fused)
            left = ~np.isnan(z[:, cols])
            iso = np.asarray(ll.isolated)
            hit = np.flatnonzero(iso >= 0)
            left[hit, iso[hit]] = False
            left[~left.any(axis=1)] = True  # nothing left: a missing reading, any σ
            remain[k] = left

        scs = diagnose(self.reduced, out, **diagnose_kwargs)
        scs_sigma = np.empty((batch, len(self.sets)))
        for i, k in enumerate(self.sets):
            scs_sigma[:, i] = _fused_sigma(self.set_sigma[k])
        pattern = np.concatenate([remain[k] for k in self.sets], axis=1)
        variants, which = np.unique(pattern, axis=0, return_inverse=True)
        for v, row in enumerate(variants):
            if row.all():
                continue
            idx = np.flatnonzero(which.ravel() == v)
            sigma = np.array(self.reduced.sensor_sigma)
            for i, (k, keep) in enumerate(zip(self.sets, np.split(row, self._splits), strict=True)):
                sigma[self._set_red[k]] = scs_sigma[idx, i] = _fused_sigma(self.set_sigma[k][keep])
            variant = eqx.tree_at(lambda m: m.sensor_sigma, self.reduced, jnp.asarray(sigma))
            sub = self._rediagnose(variant, out, idx, diagnose_kwargs)
            scs = _put_rows(scs, idx, sub)

        full = np.asarray(scs.suspects) @ self._map  # bool matmul: any
        available = ~np.isnan(z)
        for k, ll in low.items():
            iso = np.asarray(ll.isolated)
            hit = np.flatnonzero(iso >= 0)
            full[hit, self._cand[k][iso[hit]]] = True
            cand = self._cand[k]
            full[np.ix_(np.asarray(ll.suspect_set), cand)] = True
            full[:, cand] &= available[:, self._cols[k]]
        rejected = np.any([np.asarray(ll.reject) for ll in low.values()], axis=0)
        return StagedDiagnosis(
            detected=jnp.asarray(rejected | np.asarray(scs.detected)),
            suspects=jnp.asarray(full),
            isolated=jnp.asarray(full.any(axis=1)),
            low_level=low,
            scs=scs,
            scs_sigma=jnp.asarray(scs_sigma),
            candidate_names=self.model.candidate_names,
            set_names=tuple(self.sets),
        )

    def _rediagnose(self, model, readings, idx, kwargs) -> Diagnosis:
        """`diagnose` of the trials `idx`, padded (repeating the last) to a power of two
        (a multiple of the device count with `devices`) so that few shapes compile."""
        size = 1 << (len(idx) - 1).bit_length()
        devices = kwargs.get("devices")
        if devices is not None:
            size = -(-size // len(devices)) * len(devices)
        rows = np.concatenate([idx, np.full(size - len(idx), idx[-1])])
        kwargs = dict(kwargs)
        if kwargs.get("params") is not None:
            kwargs["params"] = jax.tree.map(lambda a: np.asarray(a)[rows], kwargs["params"])
        sub = diagnose(model, readings[rows], **kwargs)
        return jax.tree.map(lambda a: np.asarray(a)[: len(idx)], sub)


def _put_rows(diag: Diagnosis, idx: np.ndarray, sub: Diagnosis) -> Diagnosis:
    """`diag` with its rows `idx` replaced by `sub`'s (same model structure)."""

    def put(a, b):
        a = np.array(a)
        a[idx] = b
        return jnp.asarray(a)

    return jax.tree.map(put, diag, sub)
