"""The one-pass program (`modes.one_pass._program`): each level's outputs are one
contiguous block of rows, written in the kernel's order (`_kernels._propagate` writes a
level with one dynamic_update_slice), and every row an item or a test reads was written
by an earlier level."""

import numpy as np
import pytest

from scs_jax._testing import planned, program
from scs_jax.apps.spacecraft.model import spacecraft_model
from scs_jax.examples import adder_gains
from scs_jax.examples.three_tank import three_tank_model
from scs_jax.model import Gain, Model, Sensor, families
from scs_jax.suspensions import candidate_masks

best_schedule = planned.best_schedule
detection_program, isolation_program = program.detection_program, program.isolation_program


def _sensed_ends_chain(n):
    # Only the ends sensed: n levels of one gain each, which run as one scan.
    comps = [Gain(f"g{i}", f"x{i - 1}", f"x{i}", 1.0 + 0.01 * i) for i in range(1, n + 1)]
    return Model(comps, [Sensor("a", "x0", 0.1), Sensor("b", f"x{n}", 0.1)]).build()


def _programs(model):
    fams = families(model, np.float32)
    yield detection_program(model, fams)
    for cands in ("singles", "pairs"):
        _, masks = candidate_masks(model, cands)
        for sched in {id(s): s for s in best_schedule(model, masks)}.values():
            for detect in (False, True):
                yield isolation_program(model, fams, sched, detect).program


@pytest.mark.parametrize(
    "build",
    [
        adder_gains,
        lambda: three_tank_model(cut=True),
        lambda: _sensed_ends_chain(12),
        spacecraft_model,
    ],
    ids=["adder", "three_tank", "chain", "spacecraft"],
)
def test_levels_write_contiguous_blocks_and_read_only_earlier_ones(build):
    model = build()
    scanned = False
    for prog in _programs(model):
        fixed = prog.n_sensors + 2  # sensors, DUMMY, TRASH
        written = np.zeros(prog.n_rows, bool)
        written[:fixed] = True
        expect = fixed
        for segment in prog.segments:
            levels = segment[0].member.shape[0]
            scanned |= levels > 1
            for lv in range(levels):
                for step in segment:
                    for table in (step.sensors, step.relations):
                        assert written[table[lv]].all(), "reads a row not yet written"
                block = np.concatenate([step.out[lv] for step in segment])
                np.testing.assert_array_equal(block, np.arange(expect, expect + block.size))
                written[block] = True
                expect += block.size
        assert expect == prog.n_rows
        for t in prog.tests:
            assert written[t.rows].all()
    if build is not spacecraft_model and model.n_sensors == 2:
        assert scanned  # the sensed-ends chain exercises a scanned segment


def test_pairs_test_bits_are_the_bases_node_bits():
    # `_kernels._pairs` packs each base's rejects with test_bits: bit v % 32 of word v // 32
    # for a test of node v, nothing for padding; only nodes the base changes (node_bits:
    # those it recomputes, some of which have no test).
    model = spacecraft_model()
    assert model.n_nodes > 32  # two words
    fams = families(model, np.float32)
    _, masks = candidate_masks(model, "pairs")
    for sched in {id(s): s for s in best_schedule(model, masks)}.values():
        iso = isolation_program(model, fams, sched)
        n_bases, width, n_words = iso.test_bits.shape
        assert iso.test_bits.dtype == np.uint32 and n_words == -(-model.n_nodes // 32)
        for i in range(n_bases):
            for k in range(width):
                v = int(iso.base_nodes[i, k])
                expect = np.zeros(n_words, np.uint32)
                if v < model.n_nodes:
                    expect[v // 32] = 1 << (v % 32)
                np.testing.assert_array_equal(iso.test_bits[i, k], expect)
            tested = np.bitwise_or.reduce(iso.test_bits[i], axis=0)
            np.testing.assert_array_equal(tested & ~iso.node_bits[i], 0)
