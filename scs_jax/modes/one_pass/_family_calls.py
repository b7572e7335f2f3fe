"""The family kernels' side of the one-pass mode: block sizes, and the index tables,
packed arguments and calls of `_kernels`'s kernels, cached per model object,
dtype and candidate set (the tables are built once per model; the compiled kernels are
shared by every model of the same structure)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ...model import families
from ...model import trial_index as _trial_index
from . import _kernel_call as kernel_call
from . import _kernels as flat
from ._program import detection_program, isolation_program, to_device

# Trials per family-kernel call: at most BLOCK, fewer where the program's values (rows
# x trials) would pass BLOCK_VALUES (memory), or a level's (rows per level x trials)
# LEVEL_VALUES, so that they stay in cache; at least BLOCK_MIN, as each call costs a
# few µs per level. Measured (float32, best of 3, one process): the spacecraft (62 rows
# per level) 2.2 µs per diagnosis in blocks of 512 vs 2.8 in 4096, with pairs 19 µs in
# 512 vs 25 in 128 and 31 in 4096; a 999-object chain (5 rows per level) 86 µs in 4096
# vs 101 in 1024.
BLOCK = 4096
BLOCK_VALUES = 1 << 23
LEVEL_VALUES = 1 << 15
BLOCK_MIN = 512


def block_size(model, dtype, sched, detect: bool = False) -> int:
    """Trials per family-kernel call for this model (and planned schedule; `detect`: the
    one that also detects): fixed per program, so a new batch size never recompiles."""
    fams = families(model, dtype)
    if sched is None:
        prog = _cached(model, ("detect",), lambda: to_device(detection_program(model, fams)))
    else:
        prog = _iso_program(model, fams, sched, detect).program
    per_level = prog.n_rows / max(prog.n_levels, 1)
    size = BLOCK
    while size > 64 and size * prog.n_rows > BLOCK_VALUES:
        size //= 2
    while size > BLOCK_MIN and size * per_level > LEVEL_VALUES:
        size //= 2
    return size


# --- Family kernels (`_kernels`): the tables, cached per model and candidate set.

_TABLES: dict = {}
_TABLES_MAX = 32


def _cached(model, key, build):
    full = (id(model), key)
    hit = _TABLES.get(full)
    if hit is not None and hit[0] is model:
        return hit[1]
    if len(_TABLES) >= _TABLES_MAX:
        _TABLES.pop(next(iter(_TABLES)))
    value = build()
    _TABLES[full] = (model, value)
    return value


def _kernel_args(model, dtype):
    """(kinds, device fields, sigma) of the model's families at `dtype`."""

    def build():
        fams = families(model, dtype)
        sigma = jax.device_put(np.asarray(model.sensor_sigma, jnp.dtype(dtype)))
        return fams, fams.kinds, to_device(fams.fields), sigma

    return _cached(model, ("args", jnp.dtype(dtype)), build)


def detection_tables(model, dtype):
    """(families, program, kinds, device fields, sigma) of the model's detection kernel
    at `dtype`, cached per model: what a scan of `_kernels.detect` over steps takes."""
    fams, kinds, fields, sigma = _kernel_args(model, dtype)
    prog = _cached(model, ("detect",), lambda: to_device(detection_program(model, fams)))
    return fams, prog, kinds, fields, sigma


def _iso_program(model, fams, sched, detect: bool = False):
    return _cached(
        model,
        ("isolate", sched, detect),
        lambda: to_device(isolation_program(model, fams, sched, detect)),
    )


def _fixed(model, dtype, key, prog, index) -> kernel_call.Fixed:
    def build():
        fams, kinds, fields, sigma = _kernel_args(model, dtype)
        return kernel_call.fixed(prog, kinds, fields, sigma, index, model.n_nodes)

    return _cached(model, ("fixed", jnp.dtype(dtype), key, index), build)


def _family_detect(model, readings, params, test, table):
    fams = _kernel_args(model, readings.dtype)[0]
    prog = _cached(model, ("detect",), lambda: to_device(detection_program(model, fams)))
    fix = _fixed(model, readings.dtype, ("detect",), prog, _trial_index(model, fams, params))
    return kernel_call.run(flat.detect, fix, readings, params, test, table)


def _isolate_fixed(model, dtype, params, sched) -> kernel_call.Fixed:
    fams = _kernel_args(model, dtype)[0]
    iso = _iso_program(model, fams, sched)
    return _fixed(model, dtype, ("isolate", sched), iso, _trial_index(model, fams, params))


def _family_isolate(model, readings, params, sched, test, table):
    fix = _isolate_fixed(model, readings.dtype, params, sched)
    return kernel_call.run(flat.isolate, fix, readings, params, test, table)


def _family_isolate_ahead(model, readings, params, sched, test, table) -> None:
    """Compile `_family_isolate`'s kernel for blocks like this one, without running it."""
    fix = _isolate_fixed(model, readings.dtype, params, sched)
    kernel_call.compile_ahead(flat.isolate, fix, readings, params, test, table)


def _family_detect_isolate(model, readings, params, sched, test, table):
    fams = _kernel_args(model, readings.dtype)[0]
    iso = _iso_program(model, fams, sched, True)
    index = _trial_index(model, fams, params)
    fix = _fixed(model, readings.dtype, ("both", sched), iso, index)
    return kernel_call.run(flat.detect_isolate, fix, readings, params, test, table)
