"""The single-node study (thesis §3.3.2, Figs. 11–13): exact FT tuning, SCS against its
expected curve, FT = SCS with two values, the benchmark's outputs, the notebook."""

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest

from scs_jax.studies import fig11
from scs_jax.studies import single_node as sn

ROOT = Path(__file__).resolve().parents[1]
Z = 4.0  # Monte Carlo tolerances are Z binomial standard errors (fixed keys: deterministic)
N = 4000  # trials per set in the statistical tests (one trial count: one compilation)


def _fom_se(pfa: float, pmd: float, n: int) -> float:
    """Standard error of an empirical FOM (c1 = c2 = 1) from n nominal and n faulty trials."""
    return math.sqrt(pfa * (1 - pfa) / n + pmd * (1 - pmd) / n) / 2


def _brute_force_fom(nominal, faulty, c1, c2):
    """Best FOM over every threshold that can matter: each value, each midpoint, both ends."""
    u = np.unique(np.concatenate([nominal, faulty]))
    cands = np.concatenate([[u[0] - 1], u, (u[:-1] + u[1:]) / 2, [u[-1] + 1]])
    return max(_fom_at(nominal, faulty, t, c1, c2) for t in cands)


def _fom_at(nominal, faulty, t, c1, c2):
    return 1 - (c1 * np.mean(nominal > t) + c2 * np.mean(faulty <= t)) / (c1 + c2)


@pytest.mark.parametrize("sizes", [(7, 11), (30, 20)])
@pytest.mark.parametrize("costs", [(1.0, 1.0), (3.0, 1.0), (1.0, 0.25)])
def test_optimal_ft_threshold_matches_brute_force(sizes, costs):
    rng = np.random.default_rng(sum(sizes))
    for trial in range(20):
        nominal = np.abs(rng.normal(size=sizes[0])) * 2
        faulty = np.abs(rng.normal(2.0, 1.5, size=sizes[1]))
        if trial % 2:  # ties, within and across the two sets
            nominal, faulty = np.round(nominal, 1), np.round(faulty, 1)
        t, best = sn.optimal_ft_threshold(nominal, faulty, *costs)
        assert float(best) == pytest.approx(_brute_force_fom(nominal, faulty, *costs), abs=1e-12)
        # The returned threshold achieves the returned FOM.
        assert _fom_at(nominal, faulty, float(t), *costs) == pytest.approx(float(best), abs=1e-12)


def test_optimal_ft_threshold_may_reject_everything():
    # Identical sets and cheap false alarms: rejecting every trial is best.
    x = np.array([1.0, 2.0, 3.0])
    t, best = sn.optimal_ft_threshold(x, x, 0.1, 1.0)
    assert float(t) < 1.0
    assert float(best) == pytest.approx(1 - 0.1 / 1.1)


def test_optimal_ft_threshold_does_not_retrace():
    rng = np.random.default_rng(0)
    sn.optimal_ft_threshold(rng.random(9), rng.random(9))
    size = sn.optimal_ft_threshold._cache_size()
    sn.optimal_ft_threshold(rng.random(9), rng.random(9))
    assert sn.optimal_ft_threshold._cache_size() == size


@pytest.mark.parametrize("axis", sn.AXES)
def test_scs_matches_expected_curve(axis):
    n = N
    study = sn.run_study((1.0, 4.0, 10.0), None, n, 3, axis)
    for p in study["points"]:
        s = p["scs"]
        se_pfa = math.sqrt(s["pfa_input"] * (1 - s["pfa_input"]) / n)
        assert abs(s["pfa"] - s["pfa_input"]) <= Z * se_pfa, p["ratio"]
        se = _fom_se(s["pfa_input"], s["pmd_expected"], n)
        assert abs(s["fom"] - s["fom_expected"]) <= Z * se, p["ratio"]
        assert abs(s["fresh"]["fom"] - s["fom_expected"]) <= Z * se, p["ratio"]


def test_default_bias_gives_thesis_starting_fom():
    b = sn.calibrate_bias()
    assert sn.expected_point([1.0] * 3, b)["fom_expected"] == pytest.approx(0.99, abs=1e-9)
    assert 6 < b < 7  # in units of σ0


@pytest.mark.parametrize("axis", sn.AXES)
def test_two_values_ft_equals_scs(axis):
    # With two values D = (x1 − x2)² / (σ1² + σ2²): SCS is a threshold on the range
    # |x1 − x2|, the same statistic FT thresholds. So (i) FT, tuned on the scored trials to
    # the best of all range thresholds, scores at least SCS's FOM on those trials, exactly;
    # (ii) it beats SCS only by the optimism of tuning, and on fresh trials the two agree,
    # both to within Monte Carlo noise (the population optima coincide: SCS's P(FA) is the
    # optimal one, and FT's threshold estimates the same point).
    n = N
    study = sn.run_study((1.0, 3.0, 10.0), None, n, 4, axis, n_values=2)
    for p in study["points"]:
        s, f = p["scs"], p["ft"]
        se = _fom_se(s["pfa_input"], s["pmd_expected"], n)
        assert f["fom"] >= s["fom"] - 1e-12, p["ratio"]
        assert f["fom"] - s["fom"] <= 3 * se, p["ratio"]
        assert abs(f["fresh"]["fom"] - s["fresh"]["fom"]) <= 3 * se, p["ratio"]
        assert abs(s["fom"] - s["fom_expected"]) <= Z * se, p["ratio"]


def test_three_values_ft_falls_behind_scs():
    study = sn.run_study((1.0, 10.0), None, N, 0, "sd-ratio")
    at1, at10 = study["points"]
    assert abs(at1["ft"]["fom"] - at1["scs"]["fom"]) < 0.02  # equal σ: FT is as good
    assert at10["ft"]["fresh"]["fom"] < at10["scs"]["fom"] - 0.2


def test_axis_readings_and_determinism():
    np.testing.assert_allclose(sn.sigmas_for(4.0, "sd-ratio"), [1.0, 1.0, 4.0])
    np.testing.assert_allclose(sn.sigmas_for(4.0, "variance-ratio"), [1.0, 1.0, 2.0])
    np.testing.assert_allclose(sn.sigmas_for(4.0, "variance-ratio", n_values=2), [1.0, 2.0])
    a = sn.run_study((1.0, 10.0), 5.0, sn.QUICK_TRIALS, 7, "sd-ratio")
    b = sn.run_study(
        (10.0, 1.0), 5.0, sn.QUICK_TRIALS, 7, "sd-ratio"
    )  # a point's draws: its own key
    assert a["points"][0] == b["points"][1] and a["points"][1] == b["points"][0]


def test_errors():
    with pytest.raises(ValueError, match=r"axis must be one of .*; got 'sd'"):
        sn.run_study(axis="sd")
    with pytest.raises(ValueError, match=r"ratios must include \(1.0, 10.0\).*missing \[10.0\]"):
        sn.run_study((1.0, 2.0))
    with pytest.raises(ValueError, match="n_values must be >= 2"):
        sn.sigmas_for(1.0, "sd-ratio", n_values=1)


def _benchmark():
    spec = importlib.util.spec_from_file_location(
        "bench_single_node", ROOT / "benchmarks" / "single_node.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_benchmark_quick_writes_outputs(tmp_path, capsys):
    assert _benchmark().main(["--quick", "--out", str(tmp_path)]) == 0
    printed = capsys.readouterr().out
    assert "thesis 97%" in printed and "thesis 87%" in printed
    for axis in sn.AXES:
        report = json.loads((tmp_path / f"single_node_{axis}.json").read_text())
        assert {"bias", "axis", "retention", "thesis", "points"} <= set(report)
        assert report["axis"] == axis
        assert set(report["retention"]) == {"scs", "ft"}
        assert report["thesis"] == {"scs": 0.97, "ft": 0.87}
        assert [p["ratio"] for p in report["points"]] == list(sn.QUICK_RATIOS)
        point = report["points"][0]
        assert {"pfa", "pmd", "fom", "fom_expected"} <= set(point["scs"])
        assert {"threshold", "pfa", "pmd", "fom", "fresh"} <= set(point["ft"])
        assert len(report["two_value"]["points"]) == len(sn.QUICK_RATIOS)
        assert [r["bias_sigma0"] for r in report["sensitivity"]] == list(sn.SENSITIVITY_BIASES)
        assert (tmp_path / f"single_node_{axis}.csv").exists()
        if importlib.util.find_spec("matplotlib"):
            assert (tmp_path / f"single_node_{axis}.png").exists()


def test_demo_returns_table():
    text = fig11.demo(quick=True)
    assert "sd-ratio" in text and "variance-ratio" in text and "retention" in text
