"""The benchmarks' timing hook: compile and run time of diagnose's kernels."""

import numpy as np
import pytest

from scs_jax.examples import adder_gains, adder_gains_readings
from scs_jax.timing import kernel_times, time_call


def test_time_call_counts_calls_and_returns_seconds():
    calls = []

    def fn():
        calls.append(1)
        return np.zeros(3)

    compile_s, run_s = time_call(fn, repeat=4)
    assert len(calls) == 5 and compile_s >= 0 and run_s >= 0
    assert len(calls) == 5
    time_call(fn, repeat=0)  # at least one timed call
    assert len(calls) == 7


def test_kernel_times_of_detect_and_diagnose():
    model = adder_gains()
    readings = np.repeat(adder_gains_readings(0.0), 8, axis=0)
    out = kernel_times(model, readings, repeat=2, pfa=0.01, candidates="singles")
    assert out["batch"] == 8
    for name in ("detect", "diagnose"):
        assert set(out[name]) == {"compile_s", "run_s"}
        assert out[name]["compile_s"] >= 0 and out[name]["run_s"] > 0
    with pytest.raises(ValueError):
        kernel_times(model, readings, pfa=2.0)
