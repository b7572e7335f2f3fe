"""The one-pass lint: nodes whose values share a reading, named at build, and the Monte
Carlo check of each node's nominal rejection rate against its P(FA)."""

import numpy as np
import pytest

import scs_jax as scs
from scs_jax.examples.power_bus import power_bus_model, power_bus_readings
from scs_jax.examples.three_tank import three_tank_model, three_tank_readings
from scs_jax.montecarlo import false_alarms


def test_build_names_nodes_that_receive_one_reading_twice():
    # x –g1→ y and x –g2→ w –g3→ y: node y gets s_x by two paths.
    comps = [scs.Gain("g1", "x", "y", k=2.0), scs.Gain("g2", "x", "w", k=1.0)]
    comps.append(scs.Gain("g3", "w", "y", k=2.0, reverse=False))
    comps[0] = scs.Gain("g1", "x", "y", k=2.0, reverse=False)
    with pytest.warns(scs.SharedReadingWarning, match=r"node 'y' receives 'sx' by 2 paths"):
        model = scs.Model(comps, [scs.Sensor("sx", "x", 0.1), scs.Sensor("sy", "y", 0.1)]).build()
    assert model.lint() == [
        "node 'y' receives 'sx' by 2 paths: its false-alarm rate will exceed the requested "
        "P(FA); mode='global' tests it exactly"
    ]
    # The global mode counts the reading once: D = (z_y − 2 z_x)² / (σ_y² + 4 σ_x²), dof 1.
    z = np.array([[1.0, 2.5]])
    stats = scs.detect(model, z, mode="global")
    np.testing.assert_allclose(float(stats.statistic[0, 0]), 0.25 / 0.05, rtol=1e-10)
    assert int(stats.dof[0, 0]) == 1


def test_spacecraft_and_the_adder_example_share_nothing():
    from scs_jax.apps.spacecraft.model import spacecraft_model
    from scs_jax.examples.adder_gains import adder_gains

    assert spacecraft_model().lint() == [] and adder_gains().lint() == []


@pytest.mark.parametrize(
    "build, sample, node",
    [(three_tank_model, three_tank_readings, "q3"), (power_bus_model, power_bus_readings, "i_src")],
    ids=["three_tank", "power_bus"],
)
def test_flagged_node_over_alarms_and_the_global_mode_does_not(build, sample, node):
    """Nominal trials (20,000, seed 0), pfa 0.01: the node the lint names rejects
    outside the requested P(FA)'s 95 % Wilson interval in the one-pass mode (hand-cut
    model); the global mode on the loopy model stays inside it."""
    cut = build(cut=True)
    assert any(f"node {node!r}" in m for m in cut.lint())
    z = sample(np.random.default_rng(0), 20_000)
    rows = {r["test"]: r for r in false_alarms(cut, z, pfa=0.01)}
    assert not rows[node]["consistent"] and rows[node]["lo"] > 0.01
    (whole,) = false_alarms(build(), z, pfa=0.01, mode="global")
    assert whole["consistent"], whole
