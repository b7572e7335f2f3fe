"""`diagnose` and `detect`: the driver around a consistency mode.

The driver validates the inputs, builds the threshold table, runs the mode's detection
on the batch, isolates the detected trials (compaction) with the mode's isolation, and
assembles the named result. How a suspension is checked is the mode's business
(`scs_jax.modes`): `"one_pass"` (the thesis's node propagation, the default) or
`"global"` (the whole model's least-squares parity test).
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from . import notices
from .consistency import AbstractConsistencyTest, ChiSquare
from .jaxconfig import default_cache
from .model import CompiledModel
from .model._model import RedundancyWarning
from .modes import AbstractMode, GlobalParity, NodeStats, OnePass, threshold_table
from .modes.one_pass import Values, _detect, _isolate, check, propagate  # noqa: F401
from .sharding import shard_trials
from .suspensions import candidate_masks

__all__ = [
    "Diagnosis",
    "NodeStats",
    "PrecisionWarning",
    "Values",
    "check",
    "detect",
    "diagnose",
    "propagate",
]


class PrecisionWarning(UserWarning):
    """float64 readings given while JAX's 64-bit mode is off: the diagnosis runs in
    float32."""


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
        n = self.suspects.shape[0]
        if not isinstance(trial, int | np.integer) or not -n <= trial < n:
            raise IndexError(f"trial {trial!r} is outside this batch of {n} trials.")
        row = np.asarray(self.suspects[int(trial)])
        return [n for n, s in zip(self.candidate_names, row, strict=True) if s]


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


_thresholds = eqx.filter_jit(threshold_table)  # shared by every kernel and batch shape


def _validate_params(model: CompiledModel, params, batch: int) -> dict:
    params = {} if params is None else params
    if not isinstance(params, Mapping):
        raise TypeError(
            "params must be a mapping {component: {field: [batch, ...]}}; got "
            f"{type(params).__name__}."
        )
    out = {}
    for name, fields in params.items():
        if name not in model.component_names:
            raise ValueError(
                f"params names unknown component {name!r}; components are "
                f"{list(model.component_names)}."
            )
        if not isinstance(fields, Mapping):
            raise TypeError(
                f"params[{name!r}] must be a mapping {{field: [batch, ...]}}; got "
                f"{type(fields).__name__}."
            )
        i = model.component_names.index(name)
        out[name] = {}
        for f, v in fields.items():
            if f not in model.param_fields[i]:
                raise ValueError(
                    f"params[{name!r}] names {f!r}, which is not an array field of that "
                    f"component; per-trial fields are {list(model.param_fields[i])}."
                )
            where = f"params[{name!r}][{f!r}]"
            v = _numbers(v, where)
            ref = np.shape(getattr(model.components[i], f))
            if v.shape != (batch, *ref):
                raise ValueError(
                    f"{where} must have shape {(batch, *ref)} "
                    f"(batch, then the field's shape); got {v.shape}."
                )
            if not isinstance(v, jax.core.Tracer):
                finite = np.isfinite(np.asarray(v)).reshape(batch, -1).all(axis=1)
                if not finite.all():
                    t = int(np.flatnonzero(~finite)[0])
                    raise ValueError(
                        f"{where} is not finite in trial {t} ({np.asarray(v)[t]!r}; "
                        f"{int((~finite).sum())} trial(s) in all): a component's field must "
                        "be a finite number in every trial; fix those trials or diagnose "
                        "them apart."
                    )
            out[name][f] = v
    return out


def _numbers(v, where: str) -> Array:
    """`v` as a JAX array of real numbers; TypeError naming `where` otherwise."""
    if not isinstance(v, jax.Array | np.ndarray):
        try:
            v = np.asarray(v)
        except (TypeError, ValueError) as e:  # ragged lists and the like
            raise TypeError(f"{where} must be an array of real numbers; {e}") from None
    kind = np.dtype(v.dtype).kind
    if jnp.issubdtype(v.dtype, jnp.floating) and jnp.finfo(v.dtype).bits < 32:
        raise ValueError(
            f"{where} are {np.dtype(v.dtype).name}: too coarse for the statistics (1/σ² "
            "overflows); give float32 or float64."
        )
    if kind not in "biuf":
        raise TypeError(
            f"{where} must be real numbers (float32 or float64; NaN = missing where that "
            f"is allowed); got dtype {np.dtype(v.dtype).name}."
        )
    return jnp.asarray(v)


def _as_readings(model: CompiledModel, readings) -> Array:
    """The readings as a floating JAX array [batch, n_sensors], checked before any work:
    real numbers, float32 or float64 (or integers), no ±inf (NaN = missing)."""
    if getattr(readings, "dtype", None) == np.float64 and not jax.config.jax_enable_x64:
        warnings.warn(
            "readings are float64 but JAX's 64-bit mode is off, so the diagnosis computes "
            "in float32. Enable it with jax.config.update('jax_enable_x64', True) (or "
            "JAX_ENABLE_X64=1) before any JAX computation, or give float32 readings.",
            PrecisionWarning,
            stacklevel=4,  # the caller of diagnose / detect
        )
    host = readings if isinstance(readings, np.ndarray) else None  # no round trip
    readings = _numbers(readings, "readings")
    if not jnp.issubdtype(readings.dtype, jnp.floating):
        readings = readings.astype(float)
    if readings.ndim != 2 or readings.shape[1] != model.n_sensors:
        raise ValueError(
            f"readings must have shape [batch, n_sensors={model.n_sensors}] "
            f"(sensors {list(model.sensor_names)[:4]}…); got {readings.shape}."
        )
    if readings.shape[0] == 0:
        raise ValueError("readings hold no trial: give at least one row.")
    if not isinstance(readings, jax.core.Tracer):
        host = np.asarray(readings) if host is None else host
        inf = np.isinf(host)
        if inf.any():
            t, j = (int(x[0]) for x in np.nonzero(inf))
            more = f" ({int(inf.sum())} infinite readings in all)" if inf.sum() > 1 else ""
            raise ValueError(
                f"readings[{t}, {j}] (sensor {model.sensor_names[j]!r}, trial {t}) is "
                f"{'+' if host[t, j] > 0 else '-'}inf{more}: an infinite reading is not a "
                "measurement (a saturated sensor?). Use NaN for a missing reading (it "
                "drops out of that trial), or the sensor's range limit if it saturated."
            )
    return readings


def _check_inputs(model, readings, pfa, test, mode: AbstractMode):
    default_cache()
    if not isinstance(model, CompiledModel):
        raise ValueError(f"model must be a built model (Model(...).build()); got {type(model)}.")
    readings = _as_readings(model, readings)
    names = mode.test_names(model)
    if test is None:
        test = ChiSquare(_pfa_vector(model, 0.01 if pfa is None else pfa, names))
    elif pfa is not None:
        raise ValueError("Give either pfa (for the chi-square test) or test, not both.")
    if not isinstance(test, AbstractConsistencyTest):
        raise ValueError(f"test must be a consistency test object; got {test!r}.")
    mode.validate(model, test)
    _check_test_shape(test, names, mode)
    if model.undetectable and (model.n_sensors == 0 or isinstance(mode, OnePass)):
        warnings.warn(model.undetectable, RedundancyWarning, stacklevel=3)
    return readings, test


def _check_test_shape(test, names, mode) -> None:
    """A test's threshold is a scalar or one per test of the mode."""
    dof = jax.ShapeDtypeStruct((), jnp.int32)
    shape = jax.eval_shape(test.threshold, dof).shape
    if shape not in ((), (len(names),)):
        what = (
            "the model's nodes, in model.node_names order"
            if isinstance(mode, OnePass)
            else (f"{list(names)}")
        )
        raise ValueError(
            f"test={type(test).__name__}(...) gives thresholds of shape {shape}, but this "
            f"mode runs {len(names)} tests ({what}): give its parameter as a scalar or "
            f"{len(names)} values, in that order."
        )


def _table(model, test, mode, dtype):
    table = _thresholds(model, test, dtype, mode.max_dof(model), len(mode.test_names(model)))
    if isinstance(test, ChiSquare) and not isinstance(table, jax.core.Tracer):
        _check_thresholds(np.asarray(table), test, mode.test_names(model), jnp.dtype(dtype))
    return table


def _check_thresholds(table: np.ndarray, test: ChiSquare, names, dtype) -> None:
    """Every chi-square threshold finite and > 0 at the readings' dtype: a P(FA) that
    rounds to 0 (below the dtype's tiny) never rejects, one that rounds to 1 always does."""
    bad = ~np.isfinite(table) | (table <= 0)
    if not bad.any():
        return
    d, i = (int(x[0]) for x in np.nonzero(bad))
    pfa = float(np.broadcast_to(np.asarray(test.pfa, dtype=float), (len(names),))[i])
    info = np.finfo(dtype)
    where = f"pfa={pfa!r} (test {names[i]!r}, dof {d + 1})"
    wider = " or float64 readings (with jax_enable_x64 on)" if info.bits < 64 else ""
    if np.isinf(table[d, i]) or np.isnan(table[d, i]):
        raise ValueError(
            f"{where} gives an infinite chi-square threshold in {dtype.name}: no statistic "
            f"could exceed it. {dtype.name} cannot resolve a P(FA) below about "
            f"{info.tiny:.1e} (finfo.tiny); give a larger pfa{wider}."
        )
    raise ValueError(
        f"{where} gives a zero chi-square threshold in {dtype.name}: every test would "
        f"reject. 1 - pfa must be at least {dtype.name}'s resolution below 1, "
        f"{info.epsneg:.1e} (finfo.epsneg); give a smaller pfa{wider}."
    )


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
    p = _validate_params(model, params, readings.shape[0])
    table = _table(model, test, mode, readings.dtype)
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
            an undetected trial has no suspects). False isolates every trial.
        chunk: trials per isolation call (fixed, so isolation compiles once); default
            256 for "vmap", 4096 for "unrolled", per program for "planned" (4096, fewer
            when its [rows, trials] values would pass 8M), the global mode's own otherwise.
        method: the one-pass kernel: "auto" (default) = "planned" (family kernels:
            relations of one kind as one call, the plan as index tables), "unrolled"
            (the same plan traced per candidate) or "vmap" (`scs_jax.modes.OnePass`);
            all give the same diagnoses.
        mode: how a suspension is checked: "one_pass" (the thesis's node propagation,
            default), "global" (`scs_jax.modes.GlobalParity`: the whole model as one
            least-squares system, loops and shared readings exact), or a mode object.
        devices: shard trials across these devices (`scs_jax.sharding`); the batch
            and `chunk` must be divisible by their number. Results equal one device's.

    Detection compiles once per model and batch shape; isolation once per model,
    candidate set and kernel.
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
    p = _validate_params(model, params, readings.shape[0])
    table = _table(model, test, mode, readings.dtype)
    place = (lambda t: t) if devices is None else (lambda t: shard_trials(t, devices))
    shape = (id(model), mode.name, readings.shape, readings.dtype.name)
    with notices.compiling((*shape, "detect"), "the detection kernel for this model"):
        found = mode.detect(model, readings, p, test, table, place)
    # Bookkeeping on the host (NumPy): jnp here would compile per batch size.
    detected = np.any(np.asarray(found.tests.reject), axis=-1)
    which = np.flatnonzero(detected) if compact else np.arange(readings.shape[0])
    with notices.compiling((*shape, masks.shape, chunk), "the isolation kernel for this model"):
        suspects = isolate_rows(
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
    suspects &= detected[:, None]
    return Diagnosis(
        jnp.asarray(detected),
        jnp.asarray(suspects),
        jnp.asarray(np.any(suspects, axis=-1)),
        found.tests,
        names,
        mode.test_names(model),
        found.estimate,
        found.residual,
        mode.row_names(model),
        mode.name,
    )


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


def _pfa_vector(model: CompiledModel, pfa, tests: Sequence[str] | None = None) -> np.ndarray:
    """P(FA) per test: the one-pass mode's tests are the nodes; other modes name theirs."""
    tests = model.node_names if tests is None else tuple(tests)
    per_node = tests == model.node_names
    if isinstance(pfa, Mapping):
        if not per_node:
            raise ValueError(
                f"pfa as {{node: pfa}} sets one-pass node tests; this mode runs the tests "
                f"{list(tests)}: give a scalar pfa."
            )
        out = np.full(model.n_nodes, 0.01)
        for node, p in pfa.items():
            out[model.node_index(node)] = p
        pfa = out
    try:
        arr = np.asarray(pfa, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"pfa must be a number or an array of numbers; got {pfa!r}.") from None
    if arr.shape not in ((), (len(tests),)):
        what = f"one value per node ({model.n_nodes})" if per_node else f"{len(tests)} value(s)"
        raise ValueError(f"pfa must be a scalar or {what}; got shape {arr.shape}.")
    if not np.all((arr > 0) & (arr < 1)):
        raise ValueError(f"pfa must lie in (0, 1); got {pfa!r}.")
    return arr
