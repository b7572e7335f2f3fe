"""The AC power-grid example against pandapower's WLS state estimation (IEEE 14-bus:
82 readings, 27 states). pandapower's answers were generated once into tests/data by
tests/data/make_ieee14_pandapower.py; the suite does not need pandapower."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

import scs_jax as scs
from scs_jax import GlobalParity
from scs_jax.examples.ac_grid import (
    Branch,
    BranchFlow,
    BusInjection,
    Grid,
    ac_grid_model,
    admittance,
    measure,
)

DATA = json.loads((Path(__file__).parent / "data" / "ieee14_pandapower.json").read_text())


def _grid() -> Grid:
    return Grid(
        DATA["n_buses"],
        [Branch(*b) for b in DATA["branches"]],
        [complex(g, b) for g, b in DATA["shunt"]],
        DATA["slack"],
    )


@pytest.fixture(scope="module")
def model():
    return ac_grid_model(_grid(), [tuple(m) for m in DATA["measurements"]])


def test_admittance_matrix_is_pandapowers():
    Y = np.array(DATA["ybus"][0]) + 1j * np.array(DATA["ybus"][1])
    np.testing.assert_allclose(admittance(_grid()), Y, rtol=0, atol=1e-12)


def test_relations_equal_the_complex_power_formulas(model):
    """The components' real-arithmetic relations equal S = V conj(Y V) written with
    complex phasors (`measure`), at random voltages."""
    grid = _grid()
    rng = np.random.default_rng(0)
    v = 1 + 0.05 * rng.standard_normal(grid.n_buses)
    th = 0.2 * rng.standard_normal(grid.n_buses)
    th[grid.slack] = 0.0
    x = {f"V{i}": v[i] for i in range(grid.n_buses)} | {f"th{i}": th[i] for i in range(14)}
    checked = 0
    for comp in model.components:
        assert isinstance(comp, BusInjection | BranchFlow)
        for rel in comp.relations():
            got = float(rel.fn(*(x[s] for s in rel.sources)))
            kind = rel.target[:2].lower() if rel.target[1] in "ft" else rel.target[0].lower()
            element = int(rel.target[len(kind) :])
            want = float(measure(grid, kind, element, v, th))
            assert got == pytest.approx(want, rel=1e-12, abs=1e-12), rel.target
            checked += 1
    assert checked == 68  # 28 injections, 40 flows


def test_global_mode_is_pandapowers_state_estimator(model):
    """Per noisy draw: the χ² statistic equals pandapower's J = rᵀR⁻¹r, with dof
    82 − 27 = 55 and the threshold scipy's; the estimated V and θ equal pandapower's;
    and on draws with a gross error (a flow, an injection, a voltage reading), the
    largest normalized residual names the corrupted reading, as pandapower's does, and
    suspending it leaves a consistent model (as pandapower's bad-data removal)."""
    draws = np.array(DATA["draws"])
    gross = [g["reading"] for g in DATA["gross"]]
    z = np.concatenate([draws, [g["readings"] for g in DATA["gross"]]])
    answers = DATA["answers"] + DATA["gross"]
    mode = GlobalParity(iterations=6)
    out = scs.diagnose(model, z, pfa=0.05, mode=mode, candidates=["v_8", "p_3", "pf_2"])
    J = np.array([a["J"] for a in answers])
    np.testing.assert_allclose(out.nodes.statistic[:, 0], J, rtol=1e-7)
    assert np.all(np.asarray(out.nodes.dof) == 55)
    np.testing.assert_allclose(out.nodes.threshold[:, 0], stats.chi2.ppf(0.95, 55), rtol=1e-12)
    np.testing.assert_array_equal(out.detected, J > stats.chi2.ppf(0.95, 55))
    names = model.node_names
    v = np.asarray(out.estimate)[:, [names.index(f"V{i}") for i in range(14)]]
    th = np.asarray(out.estimate)[:, [names.index(f"th{i}") for i in range(1, 14)]]
    np.testing.assert_allclose(v, [a["v"] for a in answers], atol=1e-8)
    np.testing.assert_allclose(th, [a["theta"][1:] for a in answers], atol=1e-8)
    # Normalized residuals [B, rows]: the sensors' rows come last, in sensor order.
    residual = np.abs(np.asarray(out.residual))[:, -len(model.sensor_names) :]
    worst = [model.sensor_names[j] for j in np.argmax(residual, axis=1)]
    assert worst[-3:] == gross
    assert worst == [a["largest_normalized_residual"] for a in answers]
    for k, name in enumerate(gross):
        assert DATA["gross"][k]["removed"] == [name]  # pandapower removes just that one
        trial = draws.shape[0] + k
        assert bool(np.asarray(out.suspects)[trial, out.candidate_names.index(name)])
