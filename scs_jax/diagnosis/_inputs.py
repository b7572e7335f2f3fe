"""Input checks of `diagnose` and `detect`, run on the host before any tracing.

Readings, per-trial params, P(FA) and tests are validated here and errors name the
argument, trial or object at fault and say what to do; the threshold table is built
(and checked at the readings' dtype) once per call.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import scipy.stats
from jax import Array

from .._validation import numbers as _numbers
from .._validation import traced as _traced
from ..consistency import AbstractConsistencyTest, ChiSquare, FixedThreshold, Percent
from ..jaxconfig import default_cache
from ..model import CompiledModel, RedundancyWarning
from ..modes import AbstractMode, OnePass

__all__ = ["DEFAULT_PFA", "PrecisionWarning"]

DEFAULT_PFA = 0.01
"""P(FA) of every test `pfa` leaves unset (no pfa at all, or nodes a {node: pfa} omits)."""


class PrecisionWarning(UserWarning):
    """float64 readings given while JAX's 64-bit mode is off: the diagnosis runs in
    float32."""


@eqx.filter_jit
def _threshold_kernel(test, dtype, max_dof: int, n_tests: int) -> Array:
    # The model only gives max_dof and n_tests; passing it would flatten it every call.
    dofs = jnp.arange(1, max(max_dof, 1) + 1)
    table = jax.vmap(test.threshold)(dofs)
    return jnp.broadcast_to(table.reshape(len(dofs), -1), (len(dofs), n_tests)).astype(dtype)


# Threshold tables of concrete tests, by value: a diagnose call with the same pfa (a
# Monte Carlo loop, a benchmark) reuses the table instead of running the inverse CDF.
_TABLES: dict = {}
_TABLES_MAX = 64


def _value_key(tree):
    """A hashable key of a pytree's structure and leaf values; None if a leaf is traced."""
    leaves, treedef = jax.tree.flatten(tree)
    key = []
    for leaf in leaves:
        if _traced(leaf):
            return None
        a = np.asarray(leaf)
        key.append((a.dtype.str, a.shape, a.tobytes()))
    return treedef, tuple(key)


def _chi2_table(pfa, wide, dtype, max_dof: int, n_tests: int) -> Array:
    """A concrete ChiSquare's table on the host (`scipy.stats.chi2.isf`): the JAX inverse
    CDF costs ~1 s of compile at a process's first diagnosis. P(FA) is first rounded to
    `wide` (JAX's default precision, as the kernel would hold it); one below its tiny
    gives +inf, one that rounds to 1 gives 0, as the kernel does."""
    p = np.asarray(pfa, wide).astype(np.float64).reshape(1, -1)
    dofs = np.arange(1, max(max_dof, 1) + 1, dtype=np.float64)[:, None]
    with np.errstate(all="ignore"):
        t = np.where(p < np.finfo(wide).tiny, np.inf, scipy.stats.chi2.isf(p, dofs))
    return jax.device_put(np.broadcast_to(t, (dofs.shape[0], n_tests)).astype(dtype))


def _thresholds(model, test, dtype, max_dof: int, n_tests: int) -> Array:
    """`modes.threshold_table` (same values), cached by the test's values."""
    key = _value_key(test)
    if key is None:
        return _threshold_kernel(test, jnp.dtype(dtype), max_dof, n_tests)
    # The thresholds are computed at JAX's default precision (x64 on or off), then cast.
    wide = jax.dtypes.canonicalize_dtype(jnp.float64).name
    key = (key, wide, jnp.dtype(dtype).name, max_dof, n_tests)
    hit = _TABLES.get(key)
    if hit is None:
        if len(_TABLES) >= _TABLES_MAX:
            _TABLES.pop(next(iter(_TABLES)))
        if type(test).threshold is ChiSquare.threshold:
            hit = _chi2_table(test.pfa, wide, jnp.dtype(dtype), max_dof, n_tests)
        else:
            hit = _threshold_kernel(test, jnp.dtype(dtype), max_dof, n_tests)
        _TABLES[key] = hit
    return hit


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
    if not _traced(readings):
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
    """(readings as a JAX array, the consistency test) once the model, the readings
    [batch, n_sensors], `pfa` or `test` and the mode are checked; the error names what
    is wrong. A `pfa` (default `DEFAULT_PFA`) becomes a `ChiSquare` of the mode's tests."""
    default_cache()
    if not isinstance(model, CompiledModel):
        raise ValueError(f"model must be a built model (Model(...).build()); got {type(model)}.")
    readings = _as_readings(model, readings)
    names = mode.test_names(model)
    if test is None:
        test = ChiSquare(_pfa_vector(model, DEFAULT_PFA if pfa is None else pfa, names))
    elif pfa is not None:
        raise ValueError("Give either pfa (for the chi-square test) or test, not both.")
    if not isinstance(test, AbstractConsistencyTest):
        raise ValueError(f"test must be a consistency test object; got {test!r}.")
    mode.validate(model, test)
    _check_test_shape(test, names, mode)
    if model.undetectable and (model.n_sensors == 0 or isinstance(mode, OnePass)):
        warnings.warn(model.undetectable, RedundancyWarning, stacklevel=3)
    return readings, test


_SHAPES: dict = {}  # threshold shape by the test's structure and leaf shapes


# The built-in tests' thresholds have their parameter's shape: no trace needed (an
# `eval_shape` of the chi-square inverse costs ~50-80 ms on a first call).
_PARAMETER = {ChiSquare: "pfa", FixedThreshold: "threshold_value", Percent: "threshold_value"}


def _threshold_shape(test) -> tuple[int, ...]:
    name = _PARAMETER.get(type(test))
    if name is not None:
        return tuple(np.shape(getattr(test, name)))
    leaves, treedef = jax.tree.flatten(test)
    key = (treedef, tuple((jnp.shape(x), jnp.result_type(x).name) for x in leaves))
    if key not in _SHAPES:
        if len(_SHAPES) >= _TABLES_MAX:
            _SHAPES.clear()
        dof = jax.ShapeDtypeStruct((), jnp.int32)
        _SHAPES[key] = jax.eval_shape(test.threshold, dof).shape
    return _SHAPES[key]


def _check_test_shape(test, names, mode) -> None:
    """A test's threshold is a scalar or one per test of the mode."""
    shape = _threshold_shape(test)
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
    """[max_dof, n_tests] thresholds of `test` for `mode`'s tests at `dtype` (chi-square
    thresholds checked finite and positive at that dtype)."""
    table = _thresholds(model, test, dtype, mode.max_dof(model), len(mode.test_names(model)))
    if isinstance(test, ChiSquare) and not _traced(table):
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
        out = np.full(model.n_nodes, DEFAULT_PFA)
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
