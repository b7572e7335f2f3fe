"""`diagnose` and `detect`: the driver around a consistency mode.

The driver validates the inputs, builds the threshold table, runs the mode's detection
on the batch, isolates the detected trials (compaction) with the mode's isolation, and
assembles the named result. How a suspension is checked is the mode's business
(`scs_jax.modes`): `"one_pass"` (the thesis's node propagation, the default) or
`"global"` (the whole model's least-squares parity test).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import equinox as eqx
import jax
import numpy as np
from jax import Array

from .. import notices, runtime
from .._validation import validate_params
from ..consistency import AbstractConsistencyTest
from ..model import CompiledModel
from ..modes import AbstractMode, GlobalParity, NodeStats, OnePass
from ..suspensions import candidate_masks, suspect_names
from ._inputs import PrecisionWarning, _check_inputs, _table
from ._sharding import shard_trials

__all__ = [
    "Diagnosis",
    "NodeStats",
    "PrecisionWarning",
    "detect",
    "diagnose",
    "isolate_rows",
    "resolve_mode",
]


class Diagnosis(eqx.Module):
    """Batched diagnosis. Arrays lead with the batch axis.

    detected [batch]: some test rejects with nothing suspended.
    suspects [batch, n_candidates]: detected, and every test is consistent under that
        candidate's suspension.
    isolated [batch]: at least one suspect ("isolation failed" = detected & ~isolated).
    nodes: NodeStats of the unsuspended run, [batch, n_tests] each; the tests are named
        by `node_names` (one-pass: the model's nodes; global: one test, "model").
    estimate: [batch, n_nodes] every node's estimate (one-pass: the node's WLS; global:
        the whole model's WLS, NaN where unobservable).
    residual: [batch, n_rows] normalized residual of each row (global mode; rows named by
        `row_names`): large where the inconsistency sits. None in the one-pass mode.
    """

    detected: Array
    suspects: Array
    isolated: Array
    nodes: NodeStats
    candidate_names: tuple[str, ...] = eqx.field(static=True)
    node_names: tuple[str, ...] = eqx.field(static=True)
    estimate: Array | None = None
    residual: Array | None = None
    row_names: tuple[str, ...] | None = eqx.field(static=True, default=None)
    mode: str = eqx.field(static=True, default="one_pass")

    def suspect_names(self, trial: int) -> list[str]:
        """Names of the suspects of one trial (IndexError outside the batch)."""
        return suspect_names(self.suspects, self.candidate_names, trial)


_MODES = {"one_pass": OnePass, "global": GlobalParity}


def resolve_mode(mode: str | AbstractMode | None, method: str | None = None) -> AbstractMode:
    """A mode object from a name ("one_pass", "global") or a mode object."""
    if mode is None:
        mode = "one_pass"
    if isinstance(mode, str):
        if mode not in _MODES:
            raise ValueError(
                f"mode must be 'one_pass', 'global' or a scs_jax.modes.AbstractMode; got {mode!r}."
            )
        if mode == "one_pass":
            return OnePass("auto" if method is None else method)
        mode = _MODES[mode]()
    if not isinstance(mode, AbstractMode):
        raise ValueError(
            f"mode must be 'one_pass', 'global' or a scs_jax.modes.AbstractMode; got {mode!r}."
        )
    if method not in (None, "auto") and not isinstance(mode, OnePass):
        raise ValueError(
            f"method={method!r} selects a one-pass kernel; mode {mode.name!r} has none."
        )
    if method not in (None, "auto") and isinstance(mode, OnePass) and mode.method != method:
        raise ValueError("Give the one-pass method either as method= or in OnePass(method=).")
    return mode


def detect(
    model: CompiledModel,
    readings: Array,
    *,
    pfa: float | Sequence[float] | Mapping[str, float] | None = None,
    test: AbstractConsistencyTest | None = None,
    params: Mapping[str, Mapping[str, Any]] | None = None,
    mode: str | AbstractMode = "one_pass",
) -> NodeStats:
    """Detection only: NodeStats [batch, n_tests] of the unsuspended run (no isolation).

    The statistic and dof do not depend on pfa, so threshold tuning can compute them
    once per training set. Arguments as in `diagnose`.
    """
    mode = resolve_mode(mode)
    readings, test = _check_inputs(model, readings, pfa, test, mode)
    p = validate_params(model, params, readings.shape[0])
    table = _table(model, test, mode, readings.dtype)
    with runtime.gc_paused():
        return mode.detect(model, readings, p, test, table, lambda t: t).tests


def diagnose(
    model: CompiledModel,
    readings: Array,
    *,
    pfa: float | Sequence[float] | Mapping[str, float] | None = None,
    test: AbstractConsistencyTest | None = None,
    candidates: str | Sequence[str | Sequence[str]] = "singles",
    params: Mapping[str, Mapping[str, Any]] | None = None,
    compact: bool = True,
    chunk: int | None = None,
    method: str | None = None,
    mode: str | AbstractMode = "one_pass",
    devices: Sequence[jax.Device] | None = None,
) -> Diagnosis:
    """Detect and isolate faults for a batch of trials (thesis Fig. 8), all at once.

    Args:
        model: a built model (`Model.build()`).
        readings: [batch, n_sensors] in `model.sensor_names` order; NaN = missing.
            Their dtype (float32 or float64) sets the computation's.
        pfa: SCS's P(FA) per test: a scalar, [n_nodes], or {node name: pfa} (others
            default to 0.01) in the one-pass mode; a scalar in the global mode (one
            test). Give `pfa` or `test`, not both.
        test: a consistency test (`ChiSquare`, `FixedThreshold`, `Percent`; the global
            mode takes `ChiSquare` only).
        candidates: "singles", "pairs", or a list of names / tuples of names.
        params: per-trial component fields, {component: {field: [batch, ...]}}.
        compact: isolate only the detected trials (gathered; identical results, since
            an undetected trial has no suspects) where that saves work: the one-pass
            planned kernels detect and isolate every trial in one kernel when the
            candidates compose no pairs (one compile; on the spacecraft it costs 1.6
            detections per trial), and compact with pairs. False isolates every trial.
        chunk: trials per isolation call (fixed, so isolation compiles once); default
            256 for "vmap", 4096 for "unrolled", per program for "planned" (4096, fewer
            when its [rows, trials] values would pass 8M or a level's 32k: 512 on the
            spacecraft), the global mode's own otherwise.
        method: the one-pass kernel: "auto" (default) = "planned" (family kernels:
            relations of one kind as one call, the plan as index tables), "unrolled"
            (the same plan traced per candidate) or "vmap" (`scs_jax.modes.OnePass`);
            all give the same diagnoses.
        mode: how a suspension is checked: "one_pass" (the thesis's node propagation,
            default), "global" (`scs_jax.modes.GlobalParity`: the whole model as one
            least-squares system, loops and shared readings exact), or a mode object.
        devices: shard trials across these devices (`scs_jax.diagnosis.shard_trials`); the batch
            and `chunk` must be divisible by their number. Results equal one device's.

    Kernels compile once per model structure, candidate set, kernel and dtype, whatever
    the batch size (the one-pass planned kernels: one kernel without pairs, a detection
    and an isolation kernel with them, compiled side by side on two threads). Python's
    garbage collector is paused while the kernels are built, traced and run
    (`runtime.gc_paused`).
    """
    mode = resolve_mode(mode, method)
    readings, test = _check_inputs(model, readings, pfa, test, mode)
    if chunk is not None and (
        isinstance(chunk, bool) or not isinstance(chunk, int | np.integer) or chunk < 1
    ):
        raise ValueError(f"chunk must be a positive number of trials; got {chunk!r}.")
    if devices is not None:
        devices = _check_devices(devices)
    names, masks = candidate_masks(model, candidates)
    p = validate_params(model, params, readings.shape[0])
    table = _table(model, test, mode, readings.dtype)
    place = (lambda t: t) if devices is None else (lambda t: shard_trials(t, devices))
    # Building tables and tracing kernels allocate objects by the hundred thousand:
    # no cyclic garbage collection meanwhile (`runtime.gc_paused`).
    with runtime.gc_paused():
        found, detected, suspects = _kernels(
            mode, model, readings, p, masks, test, table, chunk, place, compact, devices
        )
    suspects &= detected[:, None]
    # device_put, not jnp.asarray: that compiles an identity kernel per batch size.
    return Diagnosis(
        jax.device_put(detected),
        jax.device_put(suspects),
        jax.device_put(np.any(suspects, axis=-1)),
        found.tests,
        names,
        mode.test_names(model),
        found.estimate,
        found.residual,
        mode.row_names(model),
        mode.name,
    )


def _kernels(mode, model, readings, p, masks, test, table, chunk, place, compact, devices):
    """`diagnose`'s kernels: (Detection, detected [batch], consistent [batch, n_masks])."""
    shape = (id(model), mode.name, readings.shape, readings.dtype.name)
    what = "the diagnosis kernel for this model (detection and isolation)"
    with notices.compiling((*shape, masks.shape, chunk, "both"), what):
        both = mode.detect_and_isolate(
            model, readings, p, masks, test, table, chunk=chunk, place=place, every=not compact
        )
    if both is not None:
        found, consistent = both
        return found, np.any(np.asarray(found.tests.reject), axis=-1), consistent
    # The isolation kernel compiles on a thread of its own while detection compiles and
    # runs: XLA releases the GIL, and each compile leaves a core idle part of the time.
    # Waited for whether or not a trial is detected, so that no compile outlives a call
    # that returns. (Warm, it finds every kernel in the jit's cache: ~1 ms.)
    # Sharded kernels are placed per call: they compile when called.
    ahead = None
    if devices is None:
        ahead = runtime.in_background(
            mode.compile_isolation, model, readings, p, masks, test, table, chunk=chunk
        )
    with notices.compiling((*shape, "detect"), "the detection kernel for this model"):
        found = mode.detect(model, readings, p, test, table, place)
    # Bookkeeping on the host (NumPy): jnp here would compile per batch size.
    detected = np.any(np.asarray(found.tests.reject), axis=-1)
    which = np.flatnonzero(detected) if compact else np.arange(readings.shape[0])
    with notices.compiling((*shape, masks.shape, chunk), "the isolation kernel for this model"):
        if ahead is not None:
            ahead.result()
        consistent = isolate_rows(
            mode,
            model,
            readings,
            p,
            masks,
            test,
            table,
            which,
            chunk=chunk,
            place=place,
            carry=found.carry,
        )
    return found, detected, consistent


def _check_devices(devices) -> list:
    if isinstance(devices, jax.Device) or not isinstance(devices, Sequence | np.ndarray):
        raise TypeError(
            f"devices must be a sequence of jax.Device objects (e.g. jax.devices()); got "
            f"{devices!r}."
        )
    devices = list(devices)
    if not devices:
        raise ValueError(
            "devices is empty: give at least one jax.Device (e.g. jax.devices()), or "
            "devices=None for JAX's default placement."
        )
    for d in devices:
        if not isinstance(d, jax.Device):
            raise TypeError(f"devices must be jax.Device objects (e.g. jax.devices()); got {d!r}.")
    return devices


def isolate_rows(
    mode, model, readings, params, masks, test, table, which, *, chunk, place, carry=None
) -> np.ndarray:
    """[batch, n_masks] bool: `mode.isolate` on the trials `which` (host indices), False
    on the others. `carry`: the detection's carry of the whole batch, or None."""
    consistent = np.zeros((readings.shape[0], masks.shape[0]), dtype=bool)
    if which.size:
        sub = jax.tree.map(lambda a: np.asarray(a)[which], (readings, params))
        carry = None if carry is None else carry.take(which)
        consistent[which] = mode.isolate(
            model, *sub, masks, test, table, chunk=chunk, place=place, carry=carry
        )
    return consistent
