"""One-pass propagation and planned isolation as data: index tables for family calls.

Build step (Python, cached). Every value a kernel computes is a row of one flat
[rows, batch] array: the sensor readings, an always-unavailable row (`DUMMY`: a
suspended sensor or component, or padding), a row never used (`TRASH`: padding items
get rows of their own), then one row per *item*, a relation evaluated in some *unit*.
Unit 0 is the unsuspended run (every relation); each planned candidate is a unit that
evaluates only the relations its suspension changes (`_planned.plan`) and reads
everything else from the units it falls back on (a single: the unsuspended run; a
composed pair's joint work: its two singles, then the unsuspended run).

An item's level is one more than the levels of the items it reads. Items of one level
and one kind (`scs_jax.model.families`) are one *step*: one vmapped call with gathers of its
sources' candidate rows (sensor preference, then the lowest variance: `_messages.select`
as a chain over the padded candidates); a level's outputs are one block of rows,
numbered in the order the kernel writes them (`_level_rows`). Runs of levels
with the same steps become one `lax.scan`, so a chain of a thousand gains is one
loop, not a thousand unrolled calls. Node tests are grouped by their number of values
(one vmapped call per width), and the verdicts are segment sums over tables.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import jax
import numpy as np

from ...model import CompiledModel, Families
from ._planned import Schedule

__all__ = [
    "Isolation",
    "Program",
    "Steps",
    "Tests",
    "Unit",
    "detection_program",
    "isolation_program",
    "to_device",
]


class Unit(NamedTuple):
    suspended: frozenset[int]  # object ids
    relations: tuple[int, ...]  # positions (schedule order) this unit evaluates
    nodes: tuple[int, ...]  # nodes tested in this unit
    falls_back: tuple[int, ...]  # units read, in order, for relations it does not evaluate


class Steps(NamedTuple):
    """Items of one kind, for `levels` consecutive levels (a scan when levels > 1).

    member [L, n], sensors [L, n, n_src, ws], relations [L, n, n_src, wr], out [L, n];
    ws or wr is 0 where no item of the step has such a candidate.
    """

    kind: int
    member: np.ndarray
    sensors: np.ndarray
    relations: np.ndarray
    out: np.ndarray


class Tests(NamedTuple):
    """Node tests of one width: rows [T, width] of values, node [T] (threshold column).
    fit: the kernel also returns their statistic, dof, threshold and WLS fit (detection's
    outputs); such buckets are numbered first."""

    rows: np.ndarray
    node: np.ndarray
    fit: bool = True


class Program(NamedTuple):
    """Everything a family kernel needs, as numpy tables (see the module docstring).

    segments: each a tuple of Steps; a segment whose Steps have L > 1 levels runs as a
    scan over them. tests: by width; `n_tests` tests in all, numbered in that order
    (the buckets concatenated); test_node [n_tests]; unit_tests[u]: unit u's tests.
    """

    n_rows: int
    n_sensors: int
    segments: tuple[tuple[Steps, ...], ...]
    tests: tuple[Tests, ...]
    n_tests: int
    test_node: np.ndarray  # [n_tests]
    unit_tests: tuple[tuple[int, ...], ...]  # per unit: its tests' numbers
    node_fit: np.ndarray  # [n_nodes] each node's `Tests.fit` test (n_fit: none)

    @property
    def n_steps(self) -> int:
        return sum(len(s) for s in self.segments)

    @property
    def n_levels(self) -> int:
        return sum(s[0].member.shape[0] for s in self.segments)


def to_device(tree):
    """The tables as device arrays (ints and tuples stay: they are the static part).

    `jax.device_put`, not `jnp.asarray`: the latter compiles an identity kernel per new
    shape (~15 ms each; ~1 s for the spacecraft's tables)."""
    return jax.tree.map(lambda x: jax.device_put(x) if isinstance(x, np.ndarray) else x, tree)


def _build(model: CompiledModel, fams: Families, units: Sequence[Unit], min_slots: Sequence[int]):
    S, n_comp = model.n_sensors, len(model.component_names)
    DUMMY, TRASH = S, S + 1
    rows = S + 2
    where: list[dict[int, int]] = []
    level = {}  # row -> level
    items = []  # (level, kind, member, sensors, relations, out)

    def lookup(u: int, j: int) -> int:
        for w in (u, *units[u].falls_back):
            if j in where[w]:
                return where[w][j]
        raise AssertionError(f"relation {j} unresolved in unit {u}")

    def sensor_row(u: int, s: int) -> int:
        return DUMMY if n_comp + s in units[u].suspended else s

    for u, unit in enumerate(units):
        mine: dict[int, int] = {}
        where.append(mine)
        for p in unit.relations:
            spec = model.relations[p]
            if spec.component in unit.suspended:
                mine[spec.id] = DUMMY
                continue
            sens = [[sensor_row(u, s) for s in src.sensors] for src in spec.sources]
            rels = [[lookup(u, j) for j in src.relations] for src in spec.sources]
            lv = 1 + max((level.get(r, -1) for rs in rels for r in rs), default=-1)
            mine[spec.id] = rows
            level[rows] = lv
            items.append((lv, fams.kind_of[p], fams.member_of[p], sens, rels, rows))
            rows += 1

    tests = []  # (unit, node, rows)
    unit_tests = []
    for u, unit in enumerate(units):
        start = len(tests)
        for v in unit.nodes:
            slots = model.slots[v]
            if len(slots) < min_slots[u]:
                continue
            r = [sensor_row(u, k) if k < S else lookup(u, k - S) for k in slots]
            tests.append((u, v, r))
        unit_tests.append((start, len(tests)))
    return rows, items, tests, tuple(unit_tests), (DUMMY, TRASH)


def _pad(lists, width, fill):
    return [list(x) + [fill] * (width - len(x)) for x in lists]


def _steps(kind, group, n, width_s, width_r, n_src, dummy_row, trash_row) -> tuple:
    """Arrays for one (level, kind) group of items, padded to n items and the widths."""
    member = np.zeros(n, np.int32)
    sens = np.full((n, n_src, max(width_s, 1)), dummy_row, np.int32)
    rels = np.full((n, n_src, max(width_r, 1)), dummy_row, np.int32)
    out = np.full(n, trash_row, np.int32)
    for i, (_, _, m, s, r, o) in enumerate(group):
        member[i], out[i] = m, o
        for k in range(n_src):
            sens[i, k, : len(s[k])] = s[k]
            rels[i, k, : len(r[k])] = r[k]
    return member, sens, rels, out


# A run of at least this many levels with the same steps becomes one scan; with more
# than MAX_SEGMENTS segments left, every level goes into one padded scan.
MIN_SCAN = 3
MAX_SEGMENTS = 48


def _segments(items, fams: Families, dummy_row: int, trash_row: int):
    if not items:
        return ()
    n_levels = 1 + max(it[0] for it in items)
    by_level: list[dict[int, list]] = [{} for _ in range(n_levels)]
    for it in items:
        by_level[it[0]].setdefault(it[1], []).append(it)

    def signature(lv):
        return tuple(sorted((k, len(g)) for k, g in by_level[lv].items()))

    runs = []  # (first level, last level + 1)
    lv = 0
    while lv < n_levels:
        end = lv + 1
        while end < n_levels and signature(end) == signature(lv):
            end += 1
        if end - lv >= MIN_SCAN:
            runs.append((lv, end))
        else:
            runs.extend((x, x + 1) for x in range(lv, end))
        lv = end
    if len(runs) > MAX_SEGMENTS:
        runs = [(0, n_levels)]

    segments = []
    for a, b in runs:
        kinds = sorted({k for lv in range(a, b) for k in by_level[lv]})
        steps = []
        for k in kinds:
            groups = [by_level[lv].get(k, []) for lv in range(a, b)]
            n = max(len(g) for g in groups)
            n_src = fams.kinds[k].n_src
            ws = max((len(s) for g in groups for it in g for s in it[3]), default=0)
            wr = max((len(r) for g in groups for it in g for r in it[4]), default=0)
            parts = [_steps(k, g, n, ws, wr, n_src, dummy_row, trash_row) for g in groups]
            member, sens, rels, out = (np.stack(x) for x in zip(*parts, strict=True))
            # A table of unavailable rows only (no sensor at any source, or no relation)
            # gets width 0: the kernel then gathers nothing for it.
            sens, rels = (a if (a != dummy_row).any() else a[..., :0] for a in (sens, rels))
            steps.append(Steps(k, member, sens, rels, out))
        segments.append(tuple(steps))
    return tuple(segments)


def _level_rows(segments, n_fixed: int):
    """(segments, new row of each old row, n_rows) with the items' rows renumbered in
    the order the kernel writes them (segment, level, step, item), so that each level's
    outputs are one contiguous block of rows (`Steps.out[l]` of its steps, concatenated),
    which `_kernels._propagate` can write with one `dynamic_update_slice`. Padding items get
    rows of their own (never read)."""
    new: dict[int, int] = {}
    row = n_fixed
    outs = []
    for segment in segments:
        out = [np.empty_like(step.out) for step in segment]
        for lv in range(segment[0].out.shape[0]):
            for step, o in zip(segment, out, strict=True):
                for i, old in enumerate(step.out[lv]):
                    if old >= n_fixed:  # not padding (TRASH)
                        new[int(old)] = row
                    o[lv, i] = row
                    row += 1
        outs.append(out)
    lookup = np.arange(max([n_fixed, *new]) + 1, dtype=np.int64)
    for old, r in new.items():
        lookup[old] = r

    def remap(rows):
        return lookup[rows].astype(np.int32)

    segments = tuple(
        tuple(
            step._replace(sensors=remap(step.sensors), relations=remap(step.relations), out=o)
            for step, o in zip(segment, out, strict=True)
        )
        for segment, out in zip(segments, outs, strict=True)
    )
    return segments, lookup, row


def _program(model, fams, units, min_slots, fit=(0,)) -> Program:
    """fit: the units whose tests also give detection's outputs (`Tests.fit`)."""
    _, items, tests, unit_tests, (dummy_row, trash_row) = _build(model, fams, units, min_slots)
    segments = _segments(items, fams, dummy_row, trash_row)
    segments, lookup, n_rows = _level_rows(segments, trash_row + 1)
    tests = [(u, v, [int(lookup[r]) for r in rows]) for u, v, rows in tests]
    by_width: dict[tuple[bool, int], list[int]] = {}
    for i, (u, _, r) in enumerate(tests):
        by_width.setdefault((u not in fit, len(r)), []).append(i)
    # Tests are numbered in bucket order (fit first, then by width): the kernels
    # concatenate the buckets.
    order = [i for _, idx in sorted(by_width.items()) for i in idx]
    position = np.empty(len(tests), np.int64)
    position[order] = np.arange(len(tests))
    groups = tuple(
        Tests(
            np.array([tests[i][2] for i in idx], np.int32).reshape(len(idx), w),
            np.array([tests[i][1] for i in idx], np.int32),
            not rest,
        )
        for (rest, w), idx in sorted(by_width.items())
    )
    fits = [i for i, (u, _, _) in enumerate(tests) if u in fit]
    node_fit = np.full(model.n_nodes, len(fits), np.int32)
    for i in fits:
        node_fit[tests[i][1]] = position[i]
    return Program(
        n_rows,
        model.n_sensors,
        segments,
        groups,
        len(tests),
        np.array([tests[i][1] for i in order], np.int32),
        tuple(tuple(int(position[j]) for j in range(a, b)) for a, b in unit_tests),
        node_fit,
    )


def detection_program(model: CompiledModel, fams: Families) -> Program:
    """Unit 0 only: every relation, every node with at least one value tested."""
    unit = Unit(frozenset(), tuple(range(len(model.relations))), tuple(range(model.n_nodes)), ())
    return _program(model, fams, [unit], [1])


class Isolation(NamedTuple):
    """An isolation program and its verdict tables. Test numbers index the kernel's
    rejects [n_tests + 1, B], whose last row is False (padding); node numbers index
    [n_nodes + 1, B] (last row: padding).

    Units: 0 the unsuspended run, 1..n_bases the schedule's bases, then the composed
    pairs that test nodes jointly (`joint[k]`: the composed index of the k-th).
    """

    program: Program
    nominal: np.ndarray  # [n_nodes] each node's unsuspended test (n_tests: none)
    base_tests: np.ndarray  # [n_bases, K] each base's tests
    base_nodes: np.ndarray  # [n_bases, K] their nodes (n_nodes: padding)
    test_bits: np.ndarray  # [n_bases, K, n_words] uint32: each base test's node bit
    joint_tests: np.ndarray  # [n_joint, K'] each joint pair's tests
    joint: np.ndarray  # [n_joint] composed indices
    pair_a: np.ndarray  # [n_composed] base indices
    pair_b: np.ndarray
    node_bits: np.ndarray  # [n_bases, n_words] uint32: the nodes each base tests
    rows: np.ndarray  # [n_candidates] row of each candidate in (bases, composed)


def _padded(lists, fill) -> np.ndarray:
    width = max((len(x) for x in lists), default=0)
    out = np.full((len(lists), max(width, 1)), fill, np.int32)
    for i, x in enumerate(lists):
        out[i, : len(x)] = x
    return out


def isolation_program(
    model: CompiledModel, fams: Families, sched: Schedule, detect: bool = False
) -> Isolation:
    """Units for a planned schedule (`_planned.schedule`). detect: unit 0 is also
    the detection (every node with a value tested, `Tests.fit`), for one kernel that
    detects and isolates."""
    everything = tuple(range(len(model.relations)))
    units = [Unit(frozenset(), everything, tuple(range(model.n_nodes)), ())]
    for b in sched.bases:
        units.append(Unit(frozenset(b.suspended), b.relations, b.nodes, (0,)))
    joint = [k for k, c in enumerate(sched.composed) if c.nodes]
    for k in joint:
        c = sched.composed[k]
        off = frozenset(sched.bases[c.a].suspended) | frozenset(sched.bases[c.b].suspended)
        units.append(Unit(off, c.relations, c.nodes, (1 + c.a, 1 + c.b, 0)))
    min_slots = [1 if detect else 2] + [2] * (len(units) - 1)
    prog = _program(model, fams, units, min_slots, fit=(0,) if detect else ())
    n_tests, nb = prog.n_tests, len(sched.bases)
    nominal = np.full(model.n_nodes, n_tests, np.int32)
    for t in prog.unit_tests[0]:
        nominal[prog.test_node[t]] = t
    base = [prog.unit_tests[1 + i] for i in range(nb)]
    n_words = -(-model.n_nodes // 32)
    bits = np.zeros((nb, n_words), np.uint32)
    for i, b in enumerate(sched.bases):
        for v in b.nodes:
            bits[i, v // 32] |= np.uint32(1 << (v % 32))
    base_nodes = _padded([[prog.test_node[t] for t in ts] for ts in base], model.n_nodes)
    test_bits = np.zeros((*base_nodes.shape, n_words), np.uint32)
    i, k = np.nonzero(base_nodes < model.n_nodes)
    v = base_nodes[i, k]
    test_bits[i, k, v // 32] = np.left_shift(np.uint32(1), (v % 32).astype(np.uint32))
    return Isolation(
        prog,
        nominal,
        _padded(base, n_tests),
        base_nodes,
        test_bits,
        _padded([prog.unit_tests[1 + nb + k] for k in range(len(joint))], n_tests),
        np.array(joint, np.int32),
        np.array([c.a for c in sched.composed], np.int32),
        np.array([c.b for c in sched.composed], np.int32),
        bits,
        np.array(sched.rows, np.int32),
    )
