"""The kernels of `diagnose_series`: the one-pass mode's detection and state update
over the whole trajectory as one `lax.scan` (in fixed blocks of trajectories), and any
other mode's loop over steps of its detection."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..model import trial_index as _trial_index
from ..modes.one_pass import KernelArgs, block_size, detect_kernel, detection_tables
from ._checks import _merge
from ._types import Step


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
        out = detect_kernel(
            prog, KernelArgs(kinds, fields, sigma, z, p, index, test, table, n_nodes)
        )
        rej, stat, dof, thr, est, var = (a.T for a in out)  # [B, n_nodes] each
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
    fams, prog, kinds, fields, sigma = detection_tables(model, dtype)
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
