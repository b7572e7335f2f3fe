"""Family kernels: detection and planned isolation from index tables (`_program`).

Every value is a row of flat [rows, B] arrays (mean, variance, available) with trials
on the last axis; a step gathers its items' source rows, evaluates one kind of
relation for all of them (vmap over items and trials) and scatters the outputs. The
semantics are `modes.one_pass.propagate` / `check`, value for value.

The kernels take only arrays, kinds and tables, never the model object: a rebuilt
model with the same kinds and structure reuses the compiled kernels
(`_kernel_call` calls them jitted).
"""

from __future__ import annotations

import operator
from collections.abc import Mapping
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array, lax

from ...consistency import AbstractConsistencyTest
from ...model import Kind
from ...parity import fold, where
from ._program import Isolation, Program

__all__ = ["Args", "detect", "detect_isolate", "isolate"]

# mean, variance, available (1.0 / 0.0): [3, rows, B]. One array, not three: XLA
# updates a single loop-carried array in place, but copied three of them every level.
Flat = Array
# Per-trial fields: ((kind, field, member slots, params component), ...) (static)
TrialIndex = tuple[tuple[int, str, tuple[int, ...], str], ...]


def _initial(prog: Program, readings: Array, sigma: Array) -> Flat:
    z = readings.T
    ok = jnp.isfinite(z)
    rest = prog.n_rows - prog.n_sensors
    b = z.shape[1]
    sensors = jnp.stack(
        [where(ok, z, 0.0), jnp.broadcast_to(sigma[:, None] ** 2, z.shape), ok.astype(z.dtype)]
    )
    zero, one = jnp.zeros((rest, b), z.dtype), jnp.ones((rest, b), z.dtype)
    others = jnp.stack([zero, one, zero])
    return jnp.concatenate([sensors, others], axis=1)


def _take(x: Array, rows: Array) -> Array:
    """x[rows] along axis 0: [*rows.shape, *x.shape[1:]], for rows in bounds by
    construction (the tables). A bare gather: jnp indexing adds negative-index and
    clamping ops to each of the kernel's ~500 gathers and costs ~1 ms of tracing each."""
    dims = lax.GatherDimensionNumbers(
        offset_dims=tuple(range(rows.ndim, rows.ndim + x.ndim - 1)),
        collapsed_slice_dims=(0,),
        start_index_map=(0,),
    )
    idx = lax.expand_dims(rows, (rows.ndim,))
    mode = lax.GatherScatterMode.PROMISE_IN_BOUNDS
    return lax.gather(x, idx, dims, (1, *x.shape[1:]), mode=mode)


def _col(table: Array, c: int) -> Array:
    """table[..., c] (a static slice, without jnp indexing's tracing cost)."""
    return lax.index_in_dim(table, c, axis=table.ndim - 1, keepdims=False)


def _best(flat: Flat, rows: Array):
    """`_messages.select`'s chain over the last axis of rows [..., w]: the first available
    candidate of lowest variance (none available where w is 0)."""
    if rows.shape[-1] == 0:
        shape = (*rows.shape[:-1], flat.shape[-1])
        return jnp.zeros(shape, flat.dtype), jnp.ones(shape, flat.dtype), jnp.zeros(shape, bool)

    n_rows = flat.shape[1]
    planes = flat.reshape(3 * n_rows, flat.shape[2])  # a bitcast, no copy

    def gather(c):
        # One gather per plane: a gather of [3, ...] slabs compiles to an elementwise
        # gather plus a transpose on XLA:CPU (1.3-1.6x slower isolation, measured).
        # Rows of the [3 * rows, B] view, not of a plane's slice: inside a scan the
        # slice was copied every level (a 99-gain chain's detection 4.9 -> 35 us).
        r = _col(rows, c)
        rows_of = (r, *(lax.add(r, np.asarray(p * n_rows, r.dtype)) for p in (1, 2)))
        m, v, a = (_take(planes, x) for x in rows_of)
        return m, v, lax.gt(a, np.zeros((), a.dtype))

    m, v, a = gather(0)
    for c in range(1, rows.shape[-1]):
        m2, v2, a2 = gather(c)
        take = lax.bitwise_and(a2, lax.bitwise_or(lax.bitwise_not(a), lax.lt(v2, v)))
        m, v, a = where(take, m2, m), where(take, v2, v), lax.bitwise_or(a, a2)
    return m, v, a


def _step(kind: Kind, fields: Mapping[str, Array], trial: frozenset, tables, flat: Flat):
    """One kind's items of a level: (their output rows [n], values [3, n, B])."""
    member, sensors, relations, out = tables
    ms, vs, a_s = _best(flat, sensors)  # [n, n_src, B]
    mr, vr, a_r = _best(flat, relations)
    # Sensor preference: propagation stops at a node with a usable reading.
    x, v = where(a_s, ms, mr), where(a_s, vs, vr)
    avail = lax.reduce_and(lax.bitwise_or(a_s, a_r), (1,))
    f = {name: _take(fields[name], member) for name in kind.fields}
    axes = {name: (0 if name in trial else None) for name in kind.fields}

    def item(fi, xi, vi):
        return jax.vmap(kind.output, in_axes=(axes, 1, 1))(fi, xi, vi)

    mean_o, var_o = jax.vmap(item)(f, x, v)
    planes = (where(avail, mean_o, 0.0), where(avail, var_o, 1.0), avail)
    new = lax.concatenate(
        [lax.expand_dims(lax.convert_element_type(p, flat.dtype), (0,)) for p in planes], 0
    )
    return out, new


# Levels are written by one dynamic_update_slice each (not a scatter) in programs of at
# most UPDATE_LEVELS levels and no scan (the spacecraft's 3); a 1,000-object tree's 16
# levels ran 2x slower so (each copies all 3,666 rows).
UPDATE_LEVELS = 3


def _propagate(prog: Program, kinds, fields, trial, flat: Flat) -> Flat:
    scatter = len(prog.segments) > UPDATE_LEVELS or prog.n_levels > len(prog.segments)
    for segment in prog.segments:

        def level(flat, tables, segment=segment):
            # A level's items read only earlier levels: one write for all its kinds, of
            # rows that form one block (`_program._level_rows`). XLA:CPU expands a
            # scatter into a loop over its rows, each loop costing compile time; a
            # dynamic_update_slice instead compiled the spacecraft's kernel 0.15 s
            # faster, but XLA copies all the values for it (it fuses the gathers that
            # read them): worth it only for a few levels, and never in a scan (a
            # 999-object chain ran 34 -> 2,400 us per trial).
            rows, new = zip(
                *(
                    _step(kinds[s.kind], fields[s.kind], trial.get(s.kind, frozenset()), t, flat)
                    for s, t in zip(segment, tables, strict=True)
                ),
                strict=True,
            )
            new = jnp.concatenate(new, axis=1)
            if scatter:
                return flat.at[:, jnp.concatenate(rows)].set(new, mode="promise_in_bounds")
            start = lax.index_in_dim(rows[0], 0, keepdims=False)
            zero = np.zeros((), start.dtype)
            return lax.dynamic_update_slice(flat, new, (zero, start, zero))

        tables = tuple((s.member, s.sensors, s.relations, s.out) for s in segment)
        if segment[0].member.shape[0] == 1:
            flat = level(
                flat, jax.tree.map(lambda a: lax.index_in_dim(a, 0, keepdims=False), tables)
            )
        else:
            flat, _ = jax.lax.scan(lambda c, t, level=level: (level(c, t), None), flat, tables)
    return flat


def _trial_fields(fields, params, index: TrialIndex, batch: int):
    """Family fields with per-trial params applied: [n_members, B, ...] where given.

    Returns (fields, {kind: frozenset of per-trial field names})."""
    fields = [dict(f) for f in fields]
    trial: dict[int, set] = {}
    for k, name, slots, comp in index:
        base = fields[k][name]
        if name not in trial.get(k, set()):
            base = jnp.broadcast_to(base[:, None], (base.shape[0], batch, *base.shape[1:]))
        value = params[comp][name]
        fields[k][name] = base.at[np.asarray(slots)].set(value.astype(base.dtype)[None])
        trial.setdefault(k, set()).add(name)
    return fields, {k: frozenset(v) for k, v in trial.items()}


def _tests(prog: Program, flat: Flat, test: AbstractConsistencyTest, table: Array):
    """Every node test of the program, in its order: reject [n_tests, B]; and of the
    `Tests.fit` buckets (numbered first), (statistic, dof, thr, estimate, variance)
    [n_fit, B] (empty tuple if none)."""
    mean, var, ok = flat[0], flat[1], flat[2] > 0

    def bucket(rows, node, fit):  # rows [T, w], node [T] -> outputs [T, B]
        # A node's w values as w arrays [T, B]: the statistic's sums become elementwise
        # folds that XLA fuses into one loop (a reduction per sum over [T, w, B] was
        # most of the tests' time).
        cols = range(rows.shape[1])
        z = [_take(mean, _col(rows, c)) for c in cols]
        s2 = [_take(var, _col(rows, c)) for c in cols]
        a = [_take(ok, _col(rows, c)) for c in cols]
        if fit:
            stat, dof, wls = test.fit_columns(z, s2, a)
        else:
            stat, dof = test.statistic_columns(z, s2, a)
        # A chain of selects, not a gather per trial (XLA:CPU gathers elementwise).
        thr_node = _take(table.T, node)  # [T, max dof]

        def per_node(d):  # dof d's threshold, [T] -> [T, B]
            return lax.broadcast_in_dim(_col(thr_node, d - 1), dof.shape, (0,))

        thr = per_node(1)
        for d in range(2, min(rows.shape[1], table.shape[0] + 1)):
            thr = where(lax.eq(dof, np.asarray(d, dof.dtype)), per_node(d), thr)
        res = ((dof >= 1) & (stat > thr),)
        if fit:
            res += (stat, dof, thr, wls.estimate, wls.variance)
        return res

    rejects, fits = [], []
    for t in prog.tests:
        # No tiles (a lax.map over groups of tests): with blocks that stay in cache they
        # only cost compile time (and pairs' tests ran 1.5x slower in them, measured).
        res = bucket(t.rows, t.node, t.fit)
        rejects.append(res[0])
        if t.fit:
            fits.append(res[1:])
    fit = tuple(jnp.concatenate(col) for col in zip(*fits, strict=True))
    return jnp.concatenate(rejects), fit


class Args(NamedTuple):
    """A kernel's inputs besides its program: the families' kinds and fields (per kind
    {field: [n_members, ...]}), sensor sigma [S], readings [B, S], per-trial params and
    where they go (`TrialIndex`), the test, its threshold table [max dof, n_nodes]."""

    kinds: tuple[Kind, ...]
    fields: tuple
    sigma: Array
    readings: Array
    params: dict
    index: TrialIndex
    test: AbstractConsistencyTest
    table: Array
    n_nodes: int


def _values(prog: Program, a: Args) -> Flat:
    """Every value of the program for the batch `a.readings` [B, n_sensors]."""
    fields, trial = _trial_fields(a.fields, a.params, a.index, a.readings.shape[0])
    start = _initial(prog, a.readings, a.sigma.astype(a.readings.dtype))
    return _propagate(prog, a.kinds, fields, trial, start)


def detect(prog: Program, a: Args) -> tuple[Array, ...]:
    """NodeStats fields [n_nodes, B] with nothing suspended (`NodeStats` order; nodes
    first: the caller transposes on the host, cheaper than XLA:CPU's transposes).
    prog: `_program.detection_program`."""
    rej, fit = _tests(prog, _values(prog, a), a.test, a.table)
    return _node_stats(prog, rej, fit, a.table, a.n_nodes)


def _node_stats(prog: Program, rej: Array, fit: tuple, table: Array, n_nodes: int):
    """NodeStats fields [n_nodes, B] from the fit tests (one per node with a value)."""
    stat, dof, thr, est, var = fit
    rej = rej[: stat.shape[0]]
    batch = rej.shape[1]
    pick = prog.node_fit  # a gather, not a scatter (XLA:CPU loops over a scatter's rows)
    has = (pick < stat.shape[0])[:, None]

    def fill(value, default):
        pad = jnp.full((1, batch), default, value.dtype)
        return _take(jnp.concatenate([value, pad]), pick)

    thr0 = jnp.broadcast_to(table[0][:, None], (n_nodes, batch)).astype(thr.dtype)
    return (
        fill(rej, False),
        fill(stat, 0.0),
        fill(dof, 0),
        where(has, fill(thr, 0.0), thr0),
        fill(est, 0.0),
        fill(var, jnp.inf),
    )


def isolate(iso: Isolation, a: Args) -> Array:
    """[B, n_candidates] bool: every node consistent under that candidate."""
    rej, _ = _tests(iso.program, _values(iso.program, a), a.test, a.table)
    return _consistent(iso, rej, a.n_nodes)


def detect_isolate(iso: Isolation, a: Args) -> tuple[tuple[Array, ...], Array]:
    """`detect` and `isolate` in one kernel (one compile, unit 0 computed once):
    (NodeStats fields [B, n_nodes], [B, n_candidates] bool). iso: an isolation program
    built with detect=True."""
    rej, fit = _tests(iso.program, _values(iso.program, a), a.test, a.table)
    # Trials first: on blocks that stay in cache XLA's transposes cost less than the
    # host's strided copies.
    stats = tuple(x.T for x in _node_stats(iso.program, rej, fit, a.table, a.n_nodes))
    return stats, _consistent(iso, rej, a.n_nodes)


def _consistent(iso: Isolation, rej: Array, n_nodes: int) -> Array:
    """[B, n_candidates] bool from the program's rejects [n_tests, B]."""
    batch = rej.shape[1]
    rej = jnp.concatenate([rej, jnp.zeros((1, batch), bool)])  # the padding test
    nominal = _take(rej, iso.nominal)  # [n_nodes, B]
    # A single's verdict: its own nodes' rejects, or a nominal reject elsewhere: row
    # gathers folded over a base's (few) tests. (0/1 matrix products over all tests
    # were 4 ms per block with pairs' ~1,000 tests.)
    own = _any(rej, iso.base_tests)
    nominal_x = jnp.concatenate([nominal, jnp.zeros((1, batch), bool)])
    mine = _sum(nominal_x, iso.base_nodes)  # base nodes are distinct, padding False
    n_nominal = jnp.sum(nominal, axis=0, dtype=jnp.int32)
    bad = own | (n_nominal[None] > mine)
    if iso.pair_a.shape[0]:
        bad = jnp.concatenate([bad, _pairs(iso, rej, nominal, n_nodes)])
    # Transposed here: XLA:CPU transposes [1036, 4096] bools in ~1 ms, NumPy in ~30.
    return ~_take(bad, iso.rows).T


def _sum(flags: Array, rows: Array) -> Array:
    """[m, B] int32: how many of flags[rows[i, :]] are set, for rows [m, K] (a chain of
    adds, no reduce)."""
    cols = range(rows.shape[1])
    return fold(operator.add, [_take(flags, _col(rows, k)).astype(jnp.int32) for k in cols])


def _any(rej: Array, tests: Array) -> Array:
    """[n, B]: any reject among each row of tests [n, K] (a chain of ORs, no reduce)."""
    return fold(operator.or_, [_take(rej, _col(tests, k)) for k in range(tests.shape[1])])


def _pairs(iso: Isolation, rej, nominal, n_nodes) -> Array:
    """[n_composed, B]: a pair is its singles' verdicts on the nodes only one of them
    changes, the nominal verdicts on the others, and its joint tests. Nodes are bits of
    uint32 words [W, B]. In lax ops, with the node bits of each base's tests a table
    (jnp operators and bit arithmetic on the tables cost ~0.1 s of tracing, lowering and
    compiling the pairs' kernel, measured)."""
    n_words = iso.node_bits.shape[1]
    batch = nominal.shape[1]
    u32 = np.dtype(np.uint32)

    def words(flags, bits):  # flags k x [n, B] bool, bits [n, k, W] -> [n, W, B]
        # Bits are distinct within a row, so the sum is the OR. One [n, 1, B] word at a
        # time, joined: XLA fuses an elementwise producer into the gathers of pairs that
        # read it, recomputing it per pair (20 vs 7 us per trial, measured).
        flags = [lax.convert_element_type(f, u32) for f in flags]
        out = []
        for w in range(n_words):
            bits_w = _col(bits, w)  # [n, k]
            terms = [
                lax.mul(f, lax.broadcast_in_dim(_col(bits_w, k), f.shape, (0,)))
                for k, f in enumerate(flags)
            ]
            out.append(lax.expand_dims(fold(lax.add, terms), (1,)))
        return lax.concatenate(out, 1)

    # The nominal verdicts as words [W, B]: each node's flag times its bit, summed.
    pad = lax.full((32 * n_words - n_nodes, batch), False)
    flags = lax.reshape(lax.concatenate([nominal, pad], 0), (n_words, 32, batch))
    flags = lax.convert_element_type(flags, u32)
    shifts = lax.broadcast_in_dim(
        np.left_shift(np.uint32(1), np.arange(32, dtype=u32)), flags.shape, (1,)
    )
    nom = lax.reduce(lax.mul(flags, shifts), np.uint32(0), lax.add, (1,))
    own = words(
        [_take(rej, _col(iso.base_tests, k)) for k in range(iso.base_tests.shape[1])], iso.test_bits
    )
    bits = iso.node_bits  # [n_bases, W]
    nom_b = lax.broadcast_in_dim(nom, own.shape, (1, 2))
    not_bits = lax.broadcast_in_dim(lax.bitwise_not(bits), own.shape, (0, 1))
    all_words = lax.bitwise_or(own, lax.bitwise_and(nom_b, not_bits))
    a, b = iso.pair_a, iso.pair_b
    bits_a, bits_b = _take(bits, a), _take(bits, b)
    words_a, words_b = _take(all_words, a), _take(all_words, b)
    shape = words_a.shape

    def mask(m):  # [n_composed, W] -> [n_composed, W, B]
        return lax.broadcast_in_dim(m, shape, (0, 1))

    only_a = lax.bitwise_and(bits_a, lax.bitwise_not(bits_b))
    only_b = lax.bitwise_and(bits_b, lax.bitwise_not(bits_a))
    neither = lax.bitwise_not(lax.bitwise_or(bits_a, bits_b))
    either = fold(
        lax.bitwise_or,
        [
            lax.bitwise_and(words_a, mask(only_a)),
            lax.bitwise_and(words_b, mask(only_b)),
            lax.bitwise_and(lax.broadcast_in_dim(nom, shape, (1, 2)), mask(neither)),
        ],
    )
    # A reduction over the words, not a fold of their slices (1.2x slower kernel).
    pair_bad = lax.reduce_or(lax.ne(either, lax.full(shape, 0, u32)), (1,))
    if iso.joint.shape[0]:
        # A scatter, not a gather by pair: XLA fused the joint tests into such a gather
        # and ran the pairs' kernel 2x slower (measured).
        joint = lax.bitwise_or(_take(pair_bad, iso.joint), _any(rej, iso.joint_tests))
        pair_bad = pair_bad.at[iso.joint].set(joint, mode="promise_in_bounds")
    return pair_bad
