"""Isolability of two loopy systems against faultdiagnosistoolbox (FDT), and their one-pass cuts.

FDT's `DiagnosisModel.IsolabilityAnalysis()` returns im [n_f, n_f] with im[i, j] = 1
when fault i cannot be isolated from fault j (its docstring states the converse, but
the code sets im[i, j] = 0 exactly when f_i stays detectable with f_j's equations
removed): the same reading as `scs.isolability`'s matrix[i, j] = "candidate j is a
suspect when object i is faulty". Each FDT equation carries one fault, named
"f" + the scs object it belongs to, so the matrices compare entry by entry.

Both systems are linear, and a linear model's isolability under exact arithmetic equals
its structural isolability unless some structurally nonsingular block of the
constraint Jacobian is numerically singular (parallel thrust directions, a balanced
bridge). `_rank_isolability` below checks that these two systems have no such block,
with an independent rank computation on the jacfwd linearization of the forward
relations; so `scs.isolability` (global parity at vanishing noise) must return
exactly FDT's matrix, and is asserted to.
"""

import inspect

import jax
import numpy as np
import pytest
from scipy import stats

import scs_jax as scs
from scs_jax.examples.power_bus import power_bus_model, power_bus_nominal
from scs_jax.examples.three_tank import three_tank_model, three_tank_nominal, three_tank_readings
from scs_jax.montecarlo import wilson

fdt = pytest.importorskip("faultdiagnosistoolbox")
sym = pytest.importorskip("sympy")

TANK_OBJECTS = ("V1", "V2", "V3", "T1", "T2", "T3", "y1", "y2", "y3")
BUS_OBJECTS = (
    "source",
    "kcl",
    "load_1",
    "load_2",
    "load_3",
    "v_sensor",
    "i_src_sensor",
    "i_1_sensor",
)

# Isolability classes derived by hand from the MSO sets (listed in the FDT tests).
# Three tank: 9 equations, 7 unknowns, 4 MSOs
#   {T1, T2, y2, y3}, {V1, V2, V3, T2, T3, y1, y2},
#   {V1, V2, V3, T1, T3, y1, y2, y3}, {V1, V2, V3, T1, T2, T3, y1, y3}.
# The valves, T3 and y1 lie in exactly the last three, T1 and y3 in all but the
# second; no signature contains another, so the classes do not overlap.
TANK_CLASSES = (("V1", "V2", "V3", "T3", "y1"), ("T1", "y3"), ("T2",), ("y2",))
# Power bus: 8 equations, 5 unknowns, 11 MSOs (listed in the FDT test). i_2 and i_3
# appear only in kcl and their load, so every MSO holding one of kcl, load_2, load_3
# holds all three; every other object has its own signature, none inside another.
BUS_CLASSES = (
    ("kcl", "load_2", "load_3"),
    ("source",),
    ("load_1",),
    ("v_sensor",),
    ("i_src_sensor",),
    ("i_1_sensor",),
)


def _from_classes(names, classes):
    """matrix[i, j] = objects i and j share a class (isolability is an equivalence here)."""
    cls = {n: k for k, c in enumerate(classes) for n in c}
    return np.array([[cls[a] == cls[b] for b in names] for a in names])


def _fdt_three_tank():
    """FDT's ThreeTank_model_sym at steady state (dp = 0), plus one fault per sensor."""
    x = ["p1", "p2", "p3", "q0", "q1", "q2", "q3"]
    f = ["f" + n for n in TANK_OBJECTS]
    z = ["y1", "y2", "y3"]
    p1, p2, p3, q0, q1, q2, q3 = sym.symbols(x)
    fv1, fv2, fv3, ft1, ft2, ft3, fy1, fy2, fy3 = sym.symbols(f)
    y1, y2, y3 = sym.symbols(z)
    rv1, rv2, rv3, ct1, ct2, ct3 = sym.symbols(["Rv1", "Rv2", "Rv3", "CT1", "CT2", "CT3"])
    rels = [
        -q1 + (p1 - p2) / rv1 + fv1,
        -q2 + (p2 - p3) / rv2 + fv2,
        -q3 + p3 / rv3 + fv3,
        (q0 - q1) / ct1 + ft1,  # FDT's -dp1 + (q0 - q1)/CT1 + fT1 with dp1 = 0
        (q1 - q2) / ct2 + ft2,
        (q2 - q3) / ct3 + ft3,
        -y1 + p1 + fy1,
        -y2 + q2 + fy2,
        -y3 + q0 + fy3,
    ]
    return fdt.DiagnosisModel(
        {
            "type": "Symbolic",
            "x": x,
            "f": f,
            "z": z,
            "parameters": ["Rv1", "Rv2", "Rv3", "CT1", "CT2", "CT3"],
            "rels": rels,
        },
        name="Three tank, steady state",
    )


def _fdt_power_bus():
    x = ["v_bus", "i_src", "i_1", "i_2", "i_3"]
    f = ["f" + n for n in BUS_OBJECTS]
    z = ["y_v", "y_isrc", "y_i1"]
    v, isrc, i1, i2, i3 = sym.symbols(x)
    fs, fk, f1, f2, f3, fyv, fyi, fy1 = sym.symbols(f)
    yv, yi, y1 = sym.symbols(z)
    e, rs, r1, r2, r3 = sym.symbols(["E", "Rs", "R1", "R2", "R3"])
    rels = [
        -isrc + (e - v) / rs + fs,
        -isrc + i1 + i2 + i3 + fk,
        -i1 + v / r1 + f1,
        -i2 + v / r2 + f2,
        -i3 + v / r3 + f3,
        -yv + v + fyv,
        -yi + isrc + fyi,
        -y1 + i1 + fy1,
    ]
    return fdt.DiagnosisModel(
        {
            "type": "Symbolic",
            "x": x,
            "f": f,
            "z": z,
            "parameters": ["E", "Rs", "R1", "R2", "R3"],
            "rels": rels,
        },
        name="28 V bus",
    )


def _fdt_matrix(model, names):
    assert list(model.f) == ["f" + n for n in names]
    return model.IsolabilityAnalysis().astype(bool)


def _mso_sets(model, names):
    return sorted(sorted(names[e] for e in mso) for mso in model.MSO())


def test_fdt_three_tank_structure():
    model = _fdt_three_tank()
    assert _mso_sets(model, TANK_OBJECTS) == sorted(
        [
            sorted(["T1", "T2", "y2", "y3"]),
            sorted(["V1", "V2", "V3", "T2", "T3", "y1", "y2"]),
            sorted(["V1", "V2", "V3", "T1", "T3", "y1", "y2", "y3"]),
            sorted(["V1", "V2", "V3", "T1", "T2", "T3", "y1", "y3"]),
        ]
    )
    np.testing.assert_array_equal(
        _fdt_matrix(model, TANK_OBJECTS), _from_classes(TANK_OBJECTS, TANK_CLASSES)
    )


def test_fdt_dynamic_three_tank_separates_more():
    # FDT's own (dynamic) model, faults fV1..fT3 only: there the tank dynamics keep V1
    # apart from {V2, V3, T3}; at steady state (above) V1, V2, V3 and T3 are one class.
    im = fdt.models.three_tank.IsolabilityAnalysis().astype(bool)
    names = ("V1", "V2", "V3", "T1", "T2", "T3")
    assert list(fdt.models.three_tank.f) == ["f" + n for n in names]
    classes = (("V1",), ("V2", "V3", "T3"), ("T1",), ("T2",))
    np.testing.assert_array_equal(im, _from_classes(names, classes))


def test_fdt_power_bus_structure():
    model = _fdt_power_bus()
    loads = ["kcl", "load_2", "load_3"]
    assert _mso_sets(model, BUS_OBJECTS) == sorted(
        sorted(m)
        for m in [
            ["source", "v_sensor", "i_src_sensor"],
            ["load_1", "v_sensor", "i_1_sensor"],
            ["source", "load_1", "i_src_sensor", "i_1_sensor"],
            [*loads, "load_1", "v_sensor", "i_src_sensor"],
            [*loads, "load_1", "source", "v_sensor"],
            [*loads, "load_1", "source", "i_src_sensor"],
            [*loads, "load_1", "i_src_sensor", "i_1_sensor"],
            [*loads, "load_1", "source", "i_1_sensor"],
            [*loads, "v_sensor", "i_src_sensor", "i_1_sensor"],
            [*loads, "source", "v_sensor", "i_1_sensor"],
            [*loads, "source", "i_src_sensor", "i_1_sensor"],
        ]
    )
    np.testing.assert_array_equal(
        _fdt_matrix(model, BUS_OBJECTS), _from_classes(BUS_OBJECTS, BUS_CLASSES)
    )


def _build_or_skip(build):
    try:
        return build()
    except ValueError as e:
        if "Propagation loop" in str(e):
            pytest.skip("loopy models do not build yet")
        raise


def _rank_isolability(model, x):
    """matrix[i, j]: with object j's rows dropped, object i's bias directions lie in the
    range of the linearized constraint matrix (no residual sees them).

    Rows: each forward relation (target − f(sources), jacfwd at node values `x`) and
    each sensor (reading − node). Object i's fault directions: unit vectors on its rows.
    """
    nodes, rows, owner = model.node_names, [], []
    for ci, comp in enumerate(model.components):
        for rel in comp.relations():
            if rel.target not in comp.outputs:
                continue
            src = [nodes.index(s) for s in rel.sources]
            grad = jax.jacfwd(rel.fn, argnums=tuple(range(len(src))))(*(x[i] for i in src))
            row = np.zeros(len(nodes))
            row[nodes.index(rel.target)] = 1.0
            for i, g in zip(src, grad, strict=True):
                row[i] -= float(g)
            rows.append(row)
            owner.append(ci)
    for si, node in enumerate(model.sensor_node):
        rows.append(np.eye(len(nodes))[node])
        owner.append(len(model.components) + si)
    h, owner = np.array(rows), np.array(owner)
    n = model.n_objects
    out = np.zeros((n, n), dtype=bool)
    for i in range(n):
        for j in range(n):
            keep = owner != j
            f = np.eye(len(rows))[keep][:, owner == i]
            rank = np.linalg.matrix_rank(h[keep])
            out[i, j] = np.linalg.matrix_rank(np.hstack([h[keep], f])) == rank
    return out


def _tank_nodes():
    p1, q = three_tank_nominal()[:2]
    return np.array([p1, p1 - q, p1 - 2 * q, q, q, q, q])  # p1 p2 p3 q0..q3, Rv = 1


def _bus_nodes():
    v, i_src, i_1 = power_bus_nominal()
    return np.array([v, i_src, i_1, v / 5.6, v / 14.0])


@pytest.mark.parametrize(
    "build, nodes, fdt_model, names",
    [
        (three_tank_model, _tank_nodes, _fdt_three_tank, TANK_OBJECTS),
        (power_bus_model, _bus_nodes, _fdt_power_bus, BUS_OBJECTS),
    ],
    ids=["three_tank", "power_bus"],
)
def test_rank_isolability_equals_structural(build, nodes, fdt_model, names):
    model = build(cut=True)
    assert model.object_names == names
    np.testing.assert_array_equal(
        _rank_isolability(model, nodes()), _fdt_matrix(fdt_model(), names)
    )


@pytest.mark.parametrize("cut", [True, False], ids=["cut", "loopy"])
@pytest.mark.parametrize(
    "system",
    [
        (three_tank_model, three_tank_nominal, _fdt_three_tank, TANK_OBJECTS),
        (power_bus_model, power_bus_nominal, _fdt_power_bus, BUS_OBJECTS),
    ],
    ids=["three_tank", "power_bus"],
)
def test_global_isolability_matches_fdt(system, cut):
    isolability = getattr(scs, "isolability", None)
    if isolability is None:
        pytest.skip("isolability not landed")
    build, nominal, fdt_model, names = system
    model = _build_or_skip(lambda: build(cut=cut))
    iso = isolability(model, nominal(), mode="global")
    assert tuple(iso.fault_names) == names
    assert tuple(iso.candidate_names) == names  # no groups: candidates = objects
    # Global parity uses the forward relations only: the cut (fewer reverses) cannot
    # change it, and on these linear, sign-consistent systems it equals FDT's matrix.
    np.testing.assert_array_equal(np.asarray(iso.matrix), _fdt_matrix(fdt_model(), names))


@pytest.mark.parametrize(
    "build, n_relations",
    [(three_tank_model, 6 + 8), (power_bus_model, 5 + 1 + 3 + 3)],
    ids=["three_tank", "power_bus"],
)
def test_loopy_models_build(build, n_relations):
    model = _build_or_skip(build)
    assert len(model.relations) == n_relations


def test_cut_models_are_acyclic_and_smaller():
    tank, bus = three_tank_model(cut=True), power_bus_model(cut=True)
    assert [r.label for r in tank.relations if r.label.startswith(("V3", "T2", "T3"))] == [
        "T2: q1 -> q2",
        "V3: p3 -> q3",
        "T3: q2 -> q3",
    ]
    assert len(tank.relations) == 10 and len(bus.relations) == 8


def test_nominal_readings_are_consistent():
    for model, z in (
        (three_tank_model(cut=True), three_tank_nominal()),
        (power_bus_model(cut=True), power_bus_nominal()),
    ):
        nodes = scs.detect(model, z[None], pfa=0.01)
        assert int(np.asarray(nodes.dof).sum()) > 0
        np.testing.assert_allclose(np.asarray(nodes.statistic), 0.0, atol=1e-12)


@pytest.mark.parametrize("pfa", [0.001, 0.01])
def test_one_pass_cut_three_tank_false_alarms(pfa):
    """The cut three-tank's one-pass check at q3 ignores a correlation, and over-alarms.

    q3's two values are V3(p3) = y1 − Rv1·y3 − Rv2·y2 (through p2 = p1 − Rv1 q1 and
    p3 = p2 − Rv2 q2) and T3(q2) = y2: both read y2. One pass treats them as
    independent, var(a − b) = 4σ² with Rv = 1, while var(y1 − y3 − 2 y2) = 6σ², so
    D ~ 1.5 χ²₁ and P(FA) = P(χ²₁ > χ²₁⁻¹(1 − pfa) / 1.5). q2's check (y2 against
    T2(T1(y3))) has independent values and keeps pfa.
    """
    model = three_tank_model(cut=True)
    n = 20_000
    z = three_tank_readings(np.random.default_rng(1), n)
    nodes = scs.detect(model, z, pfa=pfa)
    reject = np.asarray(nodes.reject)
    tested = np.asarray(nodes.dof).max(0) > 0
    assert [model.node_names[i] for i in np.flatnonzero(tested)] == ["q2", "q3"]
    expected = float(stats.chi2.sf(stats.chi2.isf(pfa, 1) / 1.5, 1))
    for node, rate in (("q2", pfa), ("q3", expected)):
        _, lo, hi = wilson(int(reject[:, model.node_index(node)].sum()), n, level=0.999)
        assert lo <= rate <= hi, (node, lo, rate, hi)
    assert expected > 3.5 * pfa


def _global_mode_or_skip():
    if "mode" not in inspect.signature(scs.diagnose).parameters:
        pytest.skip("global mode not landed")


def test_global_mode_three_tank_false_alarms():
    """One χ² over the whole (loopy) model counts y2 once: nominal P(FA) = pfa."""
    _global_mode_or_skip()
    model = _build_or_skip(three_tank_model)
    n, pfa = 20_000, 0.01
    z = three_tank_readings(np.random.default_rng(2), n)
    detected = np.asarray(scs.diagnose(model, z, pfa=pfa, mode="global").detected)
    _, lo, hi = wilson(int(detected.sum()), n, level=0.999)
    assert lo <= pfa <= hi, (lo, hi)


def test_one_pass_refuses_loopy_model():
    model = _build_or_skip(three_tank_model)
    with pytest.raises(ValueError, match="(?i)loop"):
        scs.diagnose(model, three_tank_nominal()[None], pfa=0.01)
