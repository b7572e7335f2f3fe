"""The spacecraft's noise-free isolability against faultdiagnosistoolbox (FDT).

FDT model: one equation per scs forward relation, one fault per scs object ("f" + its
name), unknowns = every node, known = every sensor reading:
  thruster_i: F_ik = f(c_i) for each axis k it pushes on, T_i = g(c_i) (Fig. 16 only);
  dynamics_k: a_k = sum of the forces on axis k;  integrator_k: r_k = h(a_k);
  each sensor: y = node.
Given as FDT's 'MatrixStruc' incidence matrices (X: unknowns, F: faults, Z: readings).
In FDT 0.12.5 im[i, j] = 1 means fault i cannot be isolated from fault j (see
tests/test_isolability_fdt.py), the same reading as `linear_isolability`'s
matrix[i, j] = "object j is a suspect when object i is faulty".

Structural and numerical isolability agree except where a structurally nonsingular
block is numerically singular: here the parallel thrust directions. Fig. 16 has none
such (each temperature sensor reads its command a second way); Fig. 17's exceptions
are asserted pair by pair below.
"""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import scs_jax as scs
from scs_jax.apps.spacecraft import faults as F
from scs_jax.apps.spacecraft.model import reading_columns, spacecraft_model
from scs_jax.apps.spacecraft.params import SpacecraftParams, force_directions
from scs_jax.apps.spacecraft.simulator import simulate
from scs_jax.studies.noise_free import noise_free_params

fdt = pytest.importorskip("faultdiagnosistoolbox")

# Thrusters whose force on the vehicle is along ±(0, 1, 1)/√2 and along ±(0, 1, −1)/√2.
PARALLEL_YZ = ((4, 7, 9, 10), (5, 6, 8, 11))


@pytest.fixture(scope="module")
def nominal_readings():
    sim = simulate(
        noise_free_params(1e-12), jax.random.PRNGKey(0), 1, F.no_fault(1), dtype=jnp.float64
    )
    return np.asarray(sim.readings)[0]


def _fdt_model(model):
    """FDT's structural model of `model`, built from its components' inputs/outputs."""
    nodes, names = list(model.node_names), list(model.object_names)
    n_obj, n_z = len(names), model.n_sensors
    X, Fm, Z = [], [], []
    for ci, comp in enumerate(model.components):
        for out in comp.outputs:  # one forward relation per output: out = fn(inputs)
            X.append([v in (*comp.inputs, out) for v in nodes])
            Fm.append(np.eye(n_obj)[ci])
            Z.append(np.zeros(n_z))
    for si, node in enumerate(np.asarray(model.sensor_node)):
        X.append(np.eye(len(nodes))[node])
        Fm.append(np.eye(n_obj)[len(model.components) + si])
        Z.append(np.eye(n_z)[si])
    return fdt.DiagnosisModel(
        {
            "type": "MatrixStruc",
            "X": np.array(X, dtype=int),
            "F": np.array(Fm, dtype=int),
            "Z": np.array(Z, dtype=int),
            "x": nodes,
            "f": ["f" + n for n in names],
            "z": list(model.sensor_names),
        },
        name="spacecraft",
    )


def _expected_differences(temperature_sensors):
    """(fault, candidate) pairs where FDT isolates and the linear analysis cannot."""
    if temperature_sensors:
        return set()  # T_i = g(c_i) reads every command a second way: no exception
    # Fig. 17: with cmd_j's equation dropped, c_j is free and enters the y and z
    # dynamics only through thruster j's direction. A bias on cmd_i moves F_i along
    # thruster i's direction; when that is parallel to thruster j's (same PARALLEL_YZ
    # group), c_j absorbs it exactly, so cmd_j stays a suspect for a cmd_i fault,
    # although structurally c_j (one unknown, two equations) leaves a residual.
    # Thrusters 1-3 (all along x) give no exception: there a_x = ΣF_x / m is one
    # equation, so c_j absorbs any x bias structurally too. Thruster faults hit both
    # of their force rows independently (two directions), so no parallelism helps them.
    return {
        (f"cmd_{i}", f"cmd_{j}")
        for group in PARALLEL_YZ
        for i, j in itertools.permutations(group, 2)
    }


def test_parallel_groups_match_the_thrust_directions():
    d = np.asarray(force_directions(SpacecraftParams()))
    s = np.sqrt(0.5)
    for group, v in zip(PARALLEL_YZ, ([0, s, s], [0, s, -s]), strict=True):
        for n in group:
            assert abs(abs(d[n - 1] @ np.array(v)) - 1) < 1e-12, n
    for n in (1, 2, 3):
        assert abs(abs(d[n - 1, 0]) - 1) < 1e-12


@pytest.mark.parametrize("temperature_sensors", [True, False], ids=["fig16", "fig17"])
def test_linear_isolability_matches_fdt(nominal_readings, temperature_sensors):
    model = spacecraft_model(temperature_sensors=temperature_sensors)
    names = tuple(model.object_names)
    iso = scs.linear_isolability(model, nominal_readings[reading_columns(model)])
    assert tuple(iso.fault_names) == names
    assert tuple(iso.candidate_names) == (*names, "gps")
    lin = np.asarray(iso.matrix)[:, : len(names)]  # drop the "gps" group column
    im = _fdt_model(model).IsolabilityAnalysis().astype(bool)
    assert np.asarray(iso.detectable).all() and im.diagonal().all()

    differ = {(names[i], names[j]) for i, j in np.argwhere(im != lin)}
    assert differ == _expected_differences(temperature_sensors)
    # Every difference is numerical inseparability of structurally separable faults.
    assert all(lin[names.index(a), names.index(b)] for a, b in differ)
    assert not any(im[names.index(a), names.index(b)] for a, b in differ)
