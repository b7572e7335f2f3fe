"""Same seeds, same study numbers: the cheap quick-mode studies of
benchmarks/study_regression.py against tests/data/study_quick_numbers.json (counts,
strings and flags exactly, floats to a relative 1e-12). The script checks them all."""

import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]
CHEAP = ("fig13", "noise_free", "fig24")  # well under a minute together


def _harness():
    spec = importlib.util.spec_from_file_location(
        "study_regression", ROOT / "benchmarks" / "study_regression.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def harness():
    return _harness()


@pytest.fixture(scope="module")
def want(harness):
    return json.loads(harness.NUMBERS.read_text())


def test_the_numbers_file_has_every_case(harness, want):
    assert set(want) == set(harness.CASES)


@pytest.mark.parametrize("name", CHEAP)
def test_same_seed_same_numbers(harness, want, name):
    diffs = list(harness.differences(want[name], harness.run_case(name), name))
    assert not diffs, "\n".join(diffs[:20])


def test_differences_are_exact_but_for_floats(harness):
    d = harness.differences
    assert not list(d({"a": [1, 0.1, "x", None]}, {"a": [1, 0.1 * (1 + 1e-14), "x", None]}))
    assert list(d({"a": 1}, {"a": 2})) and list(d({"a": 0.1}, {"a": 0.1 * (1 + 1e-10)}))
    assert list(d({"a": 1}, {"a": 1, "b": 2})) and list(d([1, 2], [1]))
    assert not list(d(float("nan"), float("nan"))) and list(d(True, 1))
