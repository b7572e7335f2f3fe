"""Diagnosis over time: state carried from step to step, the trajectory as one scan.

The thesis's software ran SCS at every time step and stored each node's WLS estimate
and variance for the next (Appendix B, `HM_Update`): an integrator's r0, v0 are last
step's estimates. Here a `Carry` says what flows:

    carry = Carry(
        init={"r": r0, "v": v0},                            # pytree, [B, ...] or [...]
        params=lambda s: {"integrator_x": {"r0": s["r"][:, 0], ...}},  # state -> params
        update=lambda s, step: {...},                       # (state, Step) -> state
    )
    out = diagnose_series(model, readings, carry=carry)     # readings [B, T, n_sensors]

At step t the model runs with `params(state_t)` (merged with the fixed `params=`), and
`state_{t+1} = update(state_t, step_t)` reads that step's unsuspended results (`Step`:
node estimates and variances, rejects, readings, the step's exogenous `inputs`). Both
functions are pure JAX on [B, ...] arrays.

The state depends on detection only (the unsuspended run), as in the thesis, so the
kernel is: the whole trajectory's detection and state update as one `lax.scan`
(one-pass mode: `scs_jax.flat.detect` inside it; compile time does not depend on T),
batched over trajectories in fixed blocks; then every detected (trajectory, step) is
isolated in one flat batch by the mode's isolation, with the params of its step. Each
step's diagnosis is exactly `diagnose` of that step's readings and params. Other modes
(the global mode) run the same semantics as a loop over steps of their detection.

Persistence (m-of-n windows) and the metrics of time are `scs_jax.persistence`:
`SeriesDiagnosis.window("3-of-5")`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from . import flat, notices
from ._inputs import _check_inputs, _numbers, _table, _validate_params
from .consistency import AbstractConsistencyTest
from .engine import isolate_rows, resolve_mode
from .model import CompiledModel
from .modes import AbstractMode, NodeStats, OnePass
from .modes.one_pass import _cached, _kernel_args, _trial_index, block_size
from .program import detection_program, to_device
from .suspensions import candidate_masks

__all__ = ["Carry", "SeriesDiagnosis", "Step", "diagnose_series"]


class Step(NamedTuple):
    """What `Carry.update` sees of step t, for a block of B trajectories.

    estimate, variance: [B, n_nodes] each node's WLS estimate x̂ and var(x̂) of the
        unsuspended run (one-pass; the global mode: the model's WLS, variance NaN).
    reject: [B, n_tests] the step's test verdicts.
    readings: [B, n_sensors] (NaN = missing). inputs: [B, n_inputs] or None.
    t: the step's index (int32 scalar).
    """

    estimate: Array
    variance: Array
    reject: Array
    readings: Array
    inputs: Array | None
    t: Array


class Carry(eqx.Module):
    """State carried between steps.

    init: pytree of arrays, [B, ...] (one per trajectory) or [...] (shared).
    params: state -> {component: {field: [B, ...]}}, the step's per-trial fields.
    update: (state, Step) -> next state, same structure, shapes and dtypes.
    """

    init: Any
    params: Callable = eqx.field(static=True)
    update: Callable = eqx.field(static=True)


class SeriesDiagnosis(eqx.Module):
    """Diagnosis of B trajectories of T steps (NumPy arrays, batch then time).

    detected [B, T]: some test rejects at that step (nothing suspended).
    reject [B, T, n_tests]: the tests' verdicts.
    suspects [B, T, n_candidates]: detected, and every test consistent under that
        candidate at that step.
    state: the carried state at the start of each step, [B, T, ...] per leaf (None
        without a carry); final_state: after the last step, [B, ...].
    nodes: NodeStats [B, T, n_tests] per step (`keep="all"`), else None.
    """

    detected: np.ndarray
    reject: np.ndarray
    suspects: np.ndarray
    state: Any
    final_state: Any
    nodes: NodeStats | None
    candidate_names: tuple[str, ...] = eqx.field(static=True)
    node_names: tuple[str, ...] = eqx.field(static=True)
    mode: str = eqx.field(static=True, default="one_pass")

    @property
    def isolated(self) -> np.ndarray:
        """[B, T]: at least one suspect at that step."""
        return self.suspects.any(axis=-1)

    def window(self, detection=None, isolation=None):
        """Persistence over the steps: `scs_jax.persistence.windowed` with these rules
        ("3-of-5", "3-consecutive", a rule object; default per step)."""
        from .persistence import windowed

        return windowed(self.detected, self.suspects, detection, isolation)


# --- input checks (host, before tracing) -------------------------------------------


def _series_readings(model, readings) -> np.ndarray:
    z = np.asarray(_numbers(readings, "readings"))
    if not np.issubdtype(z.dtype, np.floating):
        z = z.astype(float)
    if z.ndim != 3 or z.shape[2] != model.n_sensors or 0 in z.shape[:2]:
        raise ValueError(
            f"readings must have shape [trajectories, steps, n_sensors={model.n_sensors}] "
            f"with at least one trajectory and one step; got {z.shape}."
        )
    inf = np.isinf(z)
    if inf.any():
        b, t, j = (int(x[0]) for x in np.nonzero(inf))
        raise ValueError(
            f"readings[{b}, {t}, {j}] (sensor {model.sensor_names[j]!r}, trajectory {b}, "
            f"step {t}) is infinite ({int(inf.sum())} in all): use NaN for a missing "
            "reading, or the sensor's range limit if it saturated."
        )
    return z


def _series_inputs(inputs, shape) -> np.ndarray | None:
    if inputs is None:
        return None
    u = np.asarray(inputs)
    if u.ndim != 3 or u.shape[:2] != shape:
        raise ValueError(
            f"inputs must have shape [trajectories, steps, n_inputs] = {(*shape, 'k')}; "
            f"got {u.shape}."
        )
    return u


def _broadcast_state(init, batch: int, dtype):
    """The initial state as [B, ...] host arrays of the readings' float dtype."""

    def leaf(x):
        a = np.asarray(x)
        if not np.issubdtype(a.dtype, np.number):
            raise ValueError(f"Carry.init leaves must be numeric arrays; got {a.dtype}.")
        if np.issubdtype(a.dtype, np.floating):
            a = a.astype(dtype)
        if a.ndim and a.shape[0] == batch:
            return a
        return np.broadcast_to(a, (batch, *a.shape)).copy()

    return jax.tree.map(leaf, init)


def _check_carry(model, carry: Carry, state, inputs, n_tests: int, dtype) -> dict:
    """Trace `params` and `update` abstractly; return the params' shape structure."""
    batch = jax.tree.leaves(state)[0].shape[0] if jax.tree.leaves(state) else None
    try:
        shapes = jax.eval_shape(carry.params, state)
    except Exception as e:  # the user's function: say where it failed
        raise ValueError(f"Carry.params(state) failed on the initial state: {e}") from e
    if not isinstance(shapes, Mapping):
        raise ValueError("Carry.params must return {component: {field: [B, ...] array}}.")
    for comp, fields in shapes.items():
        if comp not in model.component_names:
            raise ValueError(
                f"Carry.params names unknown component {comp!r}; components are "
                f"{list(model.component_names)}."
            )
        i = model.component_names.index(comp)
        for f, v in fields.items():
            if f not in model.param_fields[i]:
                raise ValueError(
                    f"Carry.params[{comp!r}] names {f!r}, which is not an array field of "
                    f"that component; per-trial fields are {list(model.param_fields[i])}."
                )
            ref = np.shape(getattr(model.components[i], f))
            if batch is not None and v.shape != (batch, *ref):
                raise ValueError(
                    f"Carry.params[{comp!r}][{f!r}] must have shape {(batch, *ref)} "
                    f"(trajectories, then the field's shape); got {v.shape}."
                )
    n = model.n_nodes
    step = Step(
        jax.ShapeDtypeStruct((batch, n), dtype),
        jax.ShapeDtypeStruct((batch, n), dtype),
        jax.ShapeDtypeStruct((batch, n_tests), bool),
        jax.ShapeDtypeStruct((batch, model.n_sensors), dtype),
        None if inputs is None else jax.ShapeDtypeStruct((batch, inputs.shape[2]), dtype),
        jax.ShapeDtypeStruct((), jnp.int32),
    )
    try:
        new = jax.eval_shape(carry.update, state, step)
    except Exception as e:
        raise ValueError(f"Carry.update(state, step) failed on the initial state: {e}") from e
    want = jax.tree.map(lambda a: (a.shape, np.dtype(a.dtype)), state)
    got = jax.tree.map(lambda a: (a.shape, np.dtype(a.dtype)), new)
    if jax.tree.structure(want) != jax.tree.structure(got) or want != got:
        raise ValueError(
            "Carry.update must return the state's structure, shapes and dtypes "
            f"(a scan carries it); state {want}, update returned {got}."
        )
    return shapes


def _merge(fixed: Mapping, carried: Mapping) -> dict:
    out = {c: dict(f) for c, f in fixed.items()}
    for comp, fields in carried.items():
        for f, v in fields.items():
            if f in out.get(comp, {}):
                raise ValueError(
                    f"params[{comp!r}][{f!r}] is given both as a fixed param and by the "
                    "carry: give it in one place."
                )
            out.setdefault(comp, {})[f] = v
    return out


def _fixed_params(model, params, batch: int) -> dict:
    """Per-trajectory fixed params {component: {field: [B, ...]}} (the same every step)."""
    return jax.tree.map(np.asarray, _validate_params(model, params, batch))


# --- the kernels ---------------------------------------------------------------------

_NO_CARRY = Carry(init={}, params=lambda s: {}, update=lambda s, step: s)


@eqx.filter_jit
def _scan_detect(
    prog,
    kinds,
    fields,
    sigma,
    readings,
    inputs,
    state,
    fixed,
    fns,
    index,
    test,
    table,
    n_nodes,
    keep_all,
):
    """Detection of a block over the whole trajectory: readings [B, T, S]."""
    params_fn, update_fn = fns
    steps = readings.shape[1]

    def body(state, xs):
        z, u, t = xs
        p = _merge(fixed, params_fn(state))
        out = flat.detect(prog, kinds, fields, sigma, z, p, index, test, table, n_nodes)
        rej, stat, dof, thr, est, var = out
        new = update_fn(state, Step(est, var, rej, z, u, t))
        kept = (rej, state) + ((stat, dof, thr, est, var) if keep_all else ())
        return new, kept

    swap = lambda a: jnp.swapaxes(a, 0, 1)  # noqa: E731
    xs = (swap(readings), None if inputs is None else swap(inputs), jnp.arange(steps))
    final, kept = jax.lax.scan(body, state, xs)
    return final, jax.tree.map(swap, kept)


def _scan_blocks(model, mode, readings, inputs, state, fixed, carry, shapes, test, table, keep_all):
    """The one-pass scan over fixed blocks of trajectories (the last padded by repetition):
    one compile whatever the number of trajectories or steps."""
    dtype = readings.dtype
    fams, kinds, fields, sigma = _kernel_args(model, dtype)
    prog = _cached(model, ("detect",), lambda: to_device(detection_program(model, fams)))
    index = _trial_index(model, fams, _merge(fixed, shapes))
    n, steps = readings.shape[:2]
    # The scan carries [rows, block] values per step: the detection block size.
    size = min(block_size(model, dtype, None), _SERIES_BLOCK)
    outs = []
    for start in range(0, n, size):
        take = np.minimum(np.arange(start, start + size), n - 1)
        sub = jax.tree.map(lambda a, take=take: a[take], (readings, inputs, state, fixed))
        outs.append(
            _scan_detect(
                prog,
                kinds,
                fields,
                sigma,
                *sub,
                (carry.params, carry.update),
                index,
                test,
                table,
                model.n_nodes,
                keep_all,
            )
        )
    return jax.tree.map(lambda *a: np.concatenate([np.asarray(x) for x in a])[:n], *outs)


_SERIES_BLOCK = 2048  # trajectories per scan call (small padding on 10⁴, same speed)


def _loop_steps(model, mode, readings, inputs, state, fixed, carry, test, table, keep_all):
    """Any mode: a loop over steps of its detection (same semantics as the scan)."""
    params_fn = jax.jit(carry.params)
    update_fn = jax.jit(carry.update)
    kept = []
    for t in range(readings.shape[1]):
        z = jnp.asarray(readings[:, t])
        p = _merge(fixed, params_fn(state))
        found = mode.detect(model, z, p, test, table, lambda x: x)
        nodes = found.tests
        u = None if inputs is None else jnp.asarray(inputs[:, t])
        var = nodes.variance  # one test per node; the global mode: one test, no variance
        if var.shape != found.estimate.shape:
            var = jnp.full(found.estimate.shape, jnp.nan, found.estimate.dtype)
        step = Step(found.estimate, var, nodes.reject, z, u, jnp.int32(t))
        extra = tuple(nodes[1:]) if keep_all else ()
        kept.append((nodes.reject, state) + extra)
        state = update_fn(state, step)
    stacked = jax.tree.map(lambda *a: np.stack([np.asarray(x) for x in a], axis=1), *kept)
    return jax.tree.map(np.asarray, state), stacked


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
