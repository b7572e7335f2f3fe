"""Detection studies (thesis §4.4): Fig. 20, Fig. 21 and the noise-free validation.

Quick runs with fixed seeds; one run per study is shared by the tests (module fixtures),
so each (model, chunk) kernel compiles once.
"""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from scs_jax._testing import studies_common
from scs_jax.apps.spacecraft import faults as F
from scs_jax.apps.spacecraft.model import spacecraft_model
from scs_jax.apps.spacecraft.params import SpacecraftParams
from scs_jax.apps.spacecraft.scenarios import sampler
from scs_jax.montecarlo import run
from scs_jax.studies.fig20 import FIG20_PFAS, fig20
from scs_jax.studies.fig21 import FIG21_CHUNK, fig21, stuck_off_expected_extra
from scs_jax.studies.noise_free import noise_free, noise_free_markdown
from scs_jax.studies.system_pfa import nested_pair_pfa, predicted_system_pfa

ROOT = Path(__file__).parents[1]
FIG20_TRIALS = 2000  # per point: slope standard error ≈ 0.57 (binomial, 11 points)
SLOPE_TOL = 2.0  # 3.5 standard errors


@pytest.fixture(scope="module")
def f20(tmp_path_factory):
    out = tmp_path_factory.mktemp("fig20")
    report, text = fig20(out, quick=True, trials=FIG20_TRIALS, cmd_sds=(0.0,))
    return out, report, text


@pytest.fixture(scope="module")
def f21(tmp_path_factory):
    out = tmp_path_factory.mktemp("fig21")
    report, text = fig21(out, quick=True, snrs=(0.0, 2.0, 8.0))
    return out, report, text


@pytest.fixture(scope="module")
def nf(tmp_path_factory):
    out = tmp_path_factory.mktemp("noise_free")
    report, text = noise_free(out, quick=True)
    return out, report, text


def test_nested_pair_pfa_matches_chi_square_draws():
    rng = np.random.default_rng(0)
    g, h = rng.chisquare(1, 2_000_000), rng.chisquare(1, 2_000_000)
    for p in (0.001, 0.01):
        t1, t2 = stats.chi2.isf(p, 1), stats.chi2.isf(p, 2)
        mc = np.mean((g > t1) | (g + h > t2))
        assert nested_pair_pfa(p) == pytest.approx(mc, rel=0.05)
    assert predicted_system_pfa(0.01, 3, 0) == pytest.approx(1 - 0.99**3)


def test_fig20_writes_json_with_the_required_keys(f20):
    out, report, text = f20
    saved = json.loads((out / "fig20.json").read_text())
    for key in ("slope", "intercept", "r2", "thesis", "points", "sensitivity", "prediction"):
        assert key in saved
    assert saved["thesis"] == {**saved["thesis"], "slope": 2.9, "intercept": 0.00015, "r2": 0.99}
    assert [p["pfa"] for p in saved["points"]] == list(FIG20_PFAS)
    for p in saved["points"]:
        assert p["trials"] == FIG20_TRIALS
        assert p["ci"][0] <= p["system_pfa"] <= p["ci"][1]
    assert saved["sensitivity"][0]["cmd_sd"] == 0.0
    assert saved["sigma_cmd_model"] == saved["sigma_cmd_sim"] == 0.0  # SPEC §10.3 default
    assert saved["prediction"]["valid"] and saved["slope_se"] > 0
    assert (out / "fig20.csv").exists()
    assert "thesis" in text and "prediction" in text


def test_fig20_structure_is_the_analytic_one(f20):
    s = f20[1]["structure"]
    assert s["n_tested"] == 28
    assert sorted(s["duplicates"]) == sorted([f"c{i}", f"T{i}"] for i in range(1, 12))
    assert sorted(s["nested"]) == [[[f"r{k}"], [f"a{k}"]] for k in "xyz"]
    assert (s["n_plain"], s["n_nested"], s["n_independent"]) == (11, 3, 14)


def test_fig20_monte_carlo_slope_agrees_with_the_prediction(f20):
    report = f20[1]
    assert report["slope"] == pytest.approx(report["prediction"]["slope"], abs=SLOPE_TOL)
    for p in report["points"]:  # every point within 4 binomial standard errors
        se = np.sqrt(p["predicted"] * (1 - p["predicted"]) / p["trials"])
        assert abs(p["system_pfa"] - p["predicted"]) < 4 * se


def test_fig21_writes_json_and_shows_the_superstructures(f21):
    out, report, _ = f21
    saved = json.loads((out / "fig21.json").read_text())
    for key in ("points", "no_sensor", "thesis", "single_thruster_snr"):
        assert key in saved
    by_snr = {p["snr"]: p for p in saved["points"]}
    for p in saved["points"]:
        for key in (
            "mean_extra_suspects",
            "mean_extra_suspects_all",
            "mean_suspects",
            "mean_suspects_all",
            "correct_isolation_detected",
            "correct_isolation_all",
        ):
            assert key in p
        # thruster 5 and its command sensor always come together (the thesis's ≥ 1)
        assert p["mean_extra_suspects_correct"] >= 1
    ns = saved["no_sensor"]
    assert max(ns["suspect_set_sizes"], key=ns["suspect_set_sizes"].get) == "16"
    assert by_snr[0.0]["mean_extra_suspects"] == ns["mean_extra_suspects"]
    assert by_snr[8.0]["single_thruster_correct"][0] > 0.98
    assert by_snr[2.0]["mean_extra_suspects_correct"] == pytest.approx(
        stuck_off_expected_extra(2.0), abs=2.0
    )


def test_fig21_counts_equal_the_monte_carlo_harness(f21):
    report = f21[1]
    p = SpacecraftParams()
    model = spacecraft_model(p, temperature_sensors=False)
    sample = sampler(model, p, F.thruster_stuck_off(report["trials"], 5), dtype=np.float64)
    t = run(
        model,
        sample,
        report["trials"],
        seed=studies_common.point_seed(0, 0),
        chunk_size=FIG21_CHUNK,
        pfa=report["pfa"],
    )
    assert t._asdict() == report["no_sensor"]["tally"]


@pytest.mark.parametrize("key", ["fig16", "fig17"])
def test_noise_free_suspects_contain_the_faulty_object(nf, key):
    _, report, _ = nf
    m = report["models"][key]
    assert m["all_detected_covered"]
    assert not m["nominal_detected"]
    hidden = {f"thruster_{i} stuck on, commanded ON" for i in range(1, 12)}
    temps = {f"temp_{i} bias" for i in range(1, 12)} if key == "fig17" else set()
    assert set(m["undetected"]) == hidden | temps
    for e in m["faults"]:
        if e["detected"]:
            assert set(e["faulty"]) <= set(e["suspects"]) or "gps" in e["suspects"]
            assert e["consistent_across_trials"]


def test_noise_free_superstructures(nf):
    faults = {
        k: {e["fault"]: e["suspects"] for e in m["faults"]} for k, m in nf[1]["models"].items()
    }
    a, b = faults["fig16"], faults["fig17"]
    assert a["thruster_5 stuck off"] == ["thruster_5", "cmd_5"]
    assert a["temp_5 bias"] == ["thruster_5", "cmd_5", "temp_5"]
    assert a["accel_x bias"] == b["accel_x bias"] == ["accel_x"]
    assert a["gps_x bias"] == ["integrator_x", "gps_x", "gps"]
    assert len(b["thruster_5 stuck off"]) == 16  # thrusters 4–11 and their command sensors
    assert "dynamics_x" in b["thruster_1 stuck off"]


def test_noise_free_outputs_and_markdown(nf):
    out, report, text = nf
    md = noise_free_markdown(report)
    assert md.count("\n") == len(report["models"]["fig16"]["faults"]) + 1
    assert (out / "noise_free.md").read_text().strip() == md
    assert json.loads((out / "noise_free.json").read_text())["models"].keys() == {"fig16", "fig17"}
    assert "thruster_4–11" in md


def _bench(name):
    spec = importlib.util.spec_from_file_location(
        f"bench_{name}", ROOT / "benchmarks" / f"{name}.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_benchmarks_run_and_validate_arguments(tmp_path, capsys):
    noise_free_cli, fig20_cli = _bench("noise_free"), _bench("fig20")
    assert noise_free_cli.main(["--quick", "--out", str(tmp_path)]) == 0
    assert "Noise-free validation" in capsys.readouterr().out
    assert (tmp_path / "noise_free.json").exists()
    with pytest.raises(SystemExit):
        fig20_cli.main(["--trials", "0"])
