"""`diagnose_series`: checks its inputs, runs the detection kernel over the steps, then
isolates every detected (trajectory, step) in one flat batch."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from .. import notices
from ..consistency import AbstractConsistencyTest
from ..diagnosis import check_inputs as _check_inputs
from ..diagnosis import isolate_rows, resolve_mode
from ..diagnosis import threshold_table_of as _table
from ..model import CompiledModel
from ..modes import AbstractMode, NodeStats, OnePass
from ..suspensions import candidate_masks
from ._checks import (
    _broadcast_state,
    _check_carry,
    _fixed_params,
    _merge,
    _series_inputs,
    _series_readings,
)
from ._kernels import _loop_steps, _scan_blocks
from ._types import Carry, SeriesDiagnosis

_NO_CARRY = Carry(init={}, params=lambda s: {}, update=lambda s, step: s)


def diagnose_series(
    model: CompiledModel,
    readings: Array,
    *,
    carry: Carry | None = None,
    inputs: Array | None = None,
    pfa: float | Sequence[float] | Mapping[str, float] | None = None,
    test: AbstractConsistencyTest | None = None,
    candidates: str | Sequence[str | Sequence[str]] = "singles",
    params: Mapping[str, Mapping[str, Any]] | None = None,
    isolate: bool = True,
    keep: str = "verdicts",
    chunk: int | None = None,
    mode: str | AbstractMode = "one_pass",
) -> SeriesDiagnosis:
    """Diagnose B trajectories of T steps, carrying state between steps.

    Args:
        model: a built model.
        readings: [B, T, n_sensors] in `model.sensor_names` order; NaN = missing. Their
            dtype (float32 or float64) sets the computation's.
        carry: what flows from one step to the next (`Carry`); None: every step alone.
        inputs: [B, T, n_inputs] exogenous values per step, passed to `Carry.update`
            (e.g. a navigation fix), or None.
        pfa, test, candidates, chunk, mode: as in `scs_jax.diagnose`.
        params: fixed per-trajectory fields {component: {field: [B, ...]}}, the same at
            every step (the carry's params are merged in; a field may not be in both).
        isolate: False skips isolation (suspects all False).
        keep: "verdicts" (default: rejects and state per step) or "all" (also every
            step's NodeStats: [B, T, n_tests] × 6).

    Returns:
        A `SeriesDiagnosis`. Step t equals `diagnose` of that step's readings with
        the fixed params merged with the carry's params of that step's state, exactly.
    """
    mode = resolve_mode(mode)
    z = _series_readings(model, readings)
    if keep not in ("verdicts", "all"):
        raise ValueError(f"keep must be 'verdicts' or 'all'; got {keep!r}.")
    _, test = _check_inputs(model, z[:, 0], pfa, test, mode)
    n, steps = z.shape[:2]
    u = _series_inputs(inputs, (n, steps))
    u = None if u is None else u.astype(z.dtype)
    carry = _NO_CARRY if carry is None else carry
    if not isinstance(carry, Carry):
        raise ValueError(f"carry must be a scs_jax.timeseries.Carry; got {type(carry)}.")
    state = _broadcast_state(carry.init, n, z.dtype)
    has_state = bool(jax.tree.leaves(state))
    fixed = _fixed_params(model, params, n)
    names, masks = candidate_masks(model, candidates)
    n_tests = len(mode.test_names(model))
    table = _table(model, test, mode, z.dtype)
    keep_all = keep == "all"
    if isinstance(mode, OnePass) and mode.method != "vmap":
        shapes = _check_carry(model, carry, state, u, n_tests, z.dtype) if has_state else {}
        key = (id(model), id(carry), z.shape, z.dtype.name, keep_all, "series")
        with notices.compiling(key, "the time-series kernel for this model"):
            final, kept = _scan_blocks(
                model, mode, z, u, state, fixed, carry, shapes, test, table, keep_all
            )
    else:
        if has_state:
            _check_carry(model, carry, state, u, n_tests, z.dtype)
        final, kept = _loop_steps(model, mode, z, u, state, fixed, carry, test, table, keep_all)
    reject, states = kept[0], kept[1]
    detected = reject.any(axis=-1)
    suspects = np.zeros((n, steps, len(names)), bool)
    if isolate:
        b, t = np.nonzero(detected)
        if b.size:
            zs = z[b, t]
            p = jax.tree.map(lambda a: a[b], fixed)
            if has_state:
                # The carried params of each detected step, from its stored state.
                carried = jax.jit(carry.params)(jax.tree.map(lambda a: a[b, t], states))
                p = _merge(p, jax.tree.map(np.asarray, carried))
            rows = np.arange(b.size)
            suspects[b, t] = isolate_rows(
                mode,
                model,
                jnp.asarray(zs),
                p,
                masks,
                test,
                table,
                rows,
                chunk=chunk,
                place=lambda x: x,
            )
    nodes = NodeStats(reject, *kept[2:7]) if keep_all else None
    return SeriesDiagnosis(
        detected,
        reject,
        suspects,
        states if has_state else None,
        final if has_state else None,
        nodes,
        names,
        mode.test_names(model),
        mode.name,
    )
