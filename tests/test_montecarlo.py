"""Monte Carlo harness: chunking is invisible, sweeps resume, metrics are right."""

import json

import numpy as np
import pytest
from scipy.stats import binomtest

from scs_jax.apps.spacecraft import faults as F
from scs_jax.apps.spacecraft.model import spacecraft_model
from scs_jax.apps.spacecraft.params import SpacecraftParams
from scs_jax.apps.spacecraft.scenarios import sampler
from scs_jax.montecarlo import Tally, metrics, run, sweep, wilson


@pytest.fixture(scope="module")
def setup():
    p = SpacecraftParams()
    model = spacecraft_model(p)
    faults = F.concat(
        F.no_fault(300), F.sensor_bias(150, "accel_x", 9 * 0.00212), F.thruster_stuck_off(150, 5)
    )
    return model, sampler(model, p, faults)


def test_chunked_equals_unchunked(setup):
    model, sample = setup
    whole = run(model, sample, 600, seed=3, chunk_size=600, pfa=0.01)
    parts = run(model, sample, 600, seed=3, chunk_size=128, pfa=0.01)
    assert whole == parts
    assert whole.nominal == 300 and whole.faulty == 300
    assert whole.detected > 250 and whole.correct > 200


def test_run_by_fault_mode_adds_up_to_the_total(setup):
    model, sample = setup
    modes = run(model, sample, 600, seed=3, chunk_size=256, pfa=0.01, by_fault=True)
    assert modes["all"] == run(model, sample, 600, seed=3, chunk_size=600, pfa=0.01)
    assert list(modes) == ["all", "nominal", "accel_x", "thruster_5"]
    parts = [modes[k] for k in ("nominal", "accel_x", "thruster_5")]
    total = parts[0].merge(parts[1]).merge(parts[2])
    assert total == modes["all"]
    assert modes["nominal"].faulty == 0 and modes["nominal"].nominal == 300
    assert modes["accel_x"].faulty == 150 and modes["accel_x"].nominal == 0
    assert metrics(modes["thruster_5"])["pmd"][0] == 1 - modes["thruster_5"].detected / 150
    with pytest.raises(TypeError, match="by_fault must be True or False"):
        run(model, sample, 10, by_fault="yes")


def test_metrics_match_hand_computation():
    t = Tally(
        nominal=1000,
        false_alarms=30,
        faulty=500,
        detected=490,
        correct=480,
        suspects=980,
        extra=500,
        isolation_failed=5,
        any_detected=520,
        extra_correct=480,
    )
    m = metrics(t)
    assert m["pfa"][0] == 0.03 and m["pmd"][0] == 0.02
    assert m["fom"][0] == pytest.approx(1 - (0.03 + 0.02) / 2)
    assert m["correct_isolation_detected"][0] == pytest.approx(480 / 490)
    assert m["correct_isolation_all"][0] == pytest.approx(480 / 500)
    assert m["mean_extra_suspects"] == pytest.approx(500 / 490)
    assert m["mean_extra_suspects_correct"] == pytest.approx(1.0)
    ci = binomtest(30, 1000).proportion_ci(0.95, method="wilson")
    assert m["pfa"][1] == pytest.approx(ci.low, rel=1e-9)
    assert m["pfa"][2] == pytest.approx(ci.high, rel=1e-9)
    assert np.isnan(wilson(0, 0)[0])
    for k, n in [(0, 50), (50, 50), (1, 3)]:
        p, lo, hi = wilson(k, n)
        assert 0.0 <= lo <= p <= hi <= 1.0


def test_interrupted_sweep_resumes_to_the_same_records(tmp_path):
    points = [{"pfa": p} for p in (0.001, 0.002, 0.005, 0.01)]
    calls = []

    def evaluate(point):
        calls.append(point["pfa"])
        return {"value": point["pfa"] * 2}

    full = sweep(points, evaluate, tmp_path / "a.jsonl", progress=False)
    calls.clear()

    class Stop(Exception):
        pass

    def flaky(point):
        if point["pfa"] == 0.005:
            raise Stop
        return evaluate(point)

    with pytest.raises(Stop):
        sweep(points, flaky, tmp_path / "b.jsonl", progress=False)
    assert len((tmp_path / "b.jsonl").read_text().splitlines()) == 2
    calls.clear()
    resumed = sweep(points, evaluate, tmp_path / "b.jsonl", progress=False)
    assert calls == [0.005, 0.01]  # finished points were not redone
    assert resumed == full
    lines = [json.loads(x) for x in (tmp_path / "b.jsonl").read_text().splitlines()]
    assert [r["point"]["pfa"] for r in lines] == [0.001, 0.002, 0.005, 0.01]


def test_interrupted_monte_carlo_sweep_equals_uninterrupted(setup, tmp_path):
    model, sample = setup

    def evaluate(point):
        return metrics(run(model, sample, 600, seed=1, chunk_size=300, pfa=point["pfa"]))

    points = [{"pfa": 0.003}, {"pfa": 0.01}]
    full = sweep(points, evaluate, tmp_path / "full.jsonl", progress=False)
    sweep(points[:1], evaluate, tmp_path / "part.jsonl", progress=False)
    resumed = sweep(points, evaluate, tmp_path / "part.jsonl", progress=False)
    assert json.dumps(resumed) == json.dumps(full)


def test_progress_bar_says_it_is_compiling_before_the_first_chunk(setup, capsys):
    model, sample = setup
    run(model, sample, 40, seed=1, chunk_size=20, pfa=0.01, progress=True)
    err = capsys.readouterr().err
    first = err.index("compiling this model's kernels")
    assert first < err.index("20/40") < err.index("40/40")
