"""`suspensions.minimal`: supersets of a consistent suspension dropped (minimal diagnoses)."""

import itertools

import numpy as np
import pytest

import scs_jax as scs
from scs_jax.suspensions import candidate_masks, minimal


def _model():
    return scs.Model(
        components=[
            scs.Gain("pump", "power", "flow", k=2.0),
            scs.Gain("valve", "flow", "out", k=0.9),
        ],
        sensors=[
            scs.Sensor("pm", "power", 0.05),
            scs.Sensor("fm", "flow", 0.1),
            scs.Sensor("om", "out", 0.1),
            scs.Sensor("om2", "out", 0.1),
        ],
        groups=[scs.Group("outs", ("om", "om2"))],
    ).build()


def test_minimal_drops_exactly_the_supersets_of_suspects():
    model = _model()
    rng = np.random.default_rng(0)
    z = np.array([1.0, 2.0, 1.8, 1.8]) + rng.normal(0, [0.05, 0.1, 0.1, 0.1], (60, 4))
    z[:20, 2] += 2.0
    z[20:40, 1] += 1.0
    z[40:, [2, 3]] += 1.5
    diag = scs.diagnose(model, z, pfa=0.01, candidates="pairs")
    out = minimal(model, diag, "pairs")
    names, masks = candidate_masks(model, "pairs")
    objs = [set(np.flatnonzero(m)) for m in masks]
    sus = np.asarray(diag.suspects)
    for t in range(60):  # a plain loop over trials and candidate pairs
        want = [
            sus[t, i] and not any(sus[t, j] and objs[j] < objs[i] for j in range(len(names)))
            for i in range(len(names))
        ]
        np.testing.assert_array_equal(np.asarray(out.suspects[t]), want)
    assert sus.sum() > np.asarray(out.suspects).sum() > 0
    np.testing.assert_array_equal(np.asarray(out.isolated), np.asarray(diag.isolated))
    # a pair is kept only when neither of its objects is a suspect alone
    for t, i in itertools.product(range(60), range(len(names))):
        if out.suspects[t, i] and "+" in names[i]:
            a, b = names[i].split("+")
            assert not (sus[t, names.index(a)] or sus[t, names.index(b)])


def test_minimal_needs_the_candidates_the_diagnosis_ran_with():
    model = _model()
    diag = scs.diagnose(model, np.zeros((2, 4)), pfa=0.01)
    with pytest.raises(ValueError, match="pass the candidates it was run with"):
        minimal(model, diag, "pairs")
