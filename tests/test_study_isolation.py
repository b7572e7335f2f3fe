"""Isolation studies of thesis §4.4.3–4.4.4 (Figs. 22–28): quick runs write their reports
with the required keys, and the values are what the physics says they must be.

Trial counts are tiny (50 + 50) and every call reuses one batch shape per model, so the
whole file compiles a handful of kernels.
"""

import csv
import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import chi2

from scs_jax import _testing as testing
from scs_jax.apps.spacecraft.params import LN200_ACCEL_SD, SpacecraftParams
from scs_jax.studies import accel, fig27, roc

ROOT = Path(__file__).parents[1]
TRIALS = 50
SUPERSTRUCTURE = {
    "accel_x",
    "dynamics_x",
    *(f"{k}_{i}" for k in ("thruster", "cmd") for i in (1, 2, 3)),
}


@pytest.fixture(scope="module")
def fig22_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("fig22")
    report, text = roc.fig22(out, quick=True, trials=TRIALS, pfas=(1e-3, 0.03), diagnostic_pfa=0.03)
    return out, report, text


@pytest.fixture(scope="module")
def fig27_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("fig27")
    report, text = fig27.fig27(out, quick=True, trials=TRIALS, ratios=(8.0,))
    return out, report, text


def test_fig22_writes_report_with_required_keys(fig22_run):
    out, report, text = fig22_run
    on_disk = json.loads((out / "fig22.json").read_text())
    assert {"thesis", "mimu", "ln200", "points"} <= set(on_disk)
    assert len(on_disk["points"]) == 4  # 2 IMUs × 2 node P(FA)
    for p in on_disk["points"]:
        assert p["trials"] == {"nominal": TRIALS, "faulty": TRIALS}
        for key in ("pfa", "pmd", "fom", "correct_isolation_detected", "correct_isolation_all"):
            value, lo, hi = p[key]
            assert lo - 1e-12 <= value <= hi + 1e-12  # Wilson interval
    with (out / "fig22.csv").open() as fh:
        assert len(list(csv.DictReader(fh))) == 4
    assert "MIMU" in text and "thesis 95.6%–99.5%" in text
    assert on_disk["thesis"]["mimu"]["correct_isolation"] == [0.956, 0.995]


def test_fig22_mimu_fault_detected_and_accelerometer_suspected(fig22_run):
    _, report, _ = fig22_run
    mimu = [p for p in report["points"] if p["imu"] == "mimu" and p["node_pfa"] == 0.03][0]
    assert mimu["pmd"][0] <= 0.02  # λ ≈ 48 at the x acceleration node: almost never missed
    assert mimu["correct_isolation_detected"][0] >= 0.3  # at node P(FA) 0.03 false alarms
    # elsewhere (≈ 17 tests) spoil many isolations, but the accelerometer stays a suspect
    # whenever nothing else rejects:
    diag = report["diagnostics"]["mimu"]
    assert diag["suspects"]["accel_x"] == pytest.approx(
        1 - diag["without_sensor"]["some_node_rejects"], abs=0.03
    )
    # the superstructure of ~8 objects the thesis reports: accelerometer, dynamics,
    # the three x thrusters and their command sensors
    assert set(diag["top_sets"][0]["set"]) == SUPERSTRUCTURE
    ln200 = [p for p in report["points"] if p["imu"] == "ln200" and p["node_pfa"] == 0.03][0]
    assert ln200["pmd"][0] > mimu["pmd"][0]  # 2.75 σ instead of 9 σ
    assert report["ln200"]["lambda_ax"] < report["mimu"]["lambda_ax"] / 4


def test_accel_node_sigmas_and_lambda_by_hand():
    p = SpacecraftParams()
    sig = accel.accel_node_sigmas(p)
    f_sd = math.sqrt(3 * 10.0**2 + 1.0**2) / 10_000  # thrusters 1–3 on x, env 1 N
    np.testing.assert_allclose(sig, [0.00212, f_sd, 2.4], rtol=1e-12)
    lam = testing.accel._expected(p, 9 * 0.00212, 0.01, True)["lambda"]
    w = 1 / sig**2
    assert lam == pytest.approx((9 * 0.00212) ** 2 * w[0] * (1 - w[0] / w.sum()), rel=1e-9)
    red = accel.accel_node_sigmas(p.replace(redundant_accel=True), gps_to_accel=False)
    np.testing.assert_allclose(red, [0.00212, 0.00693, f_sd], rtol=1e-12)
    assert accel.accel_node_sigmas(p.replace(accel_sd=LN200_ACCEL_SD))[0] == LN200_ACCEL_SD


def test_gps_to_accel_false_leaves_three_values_at_the_accel_nodes():
    p = SpacecraftParams(redundant_accel=True)
    built = accel.accel_study_model(p)
    thesis = accel.accel_study_model(p, gps_to_accel=False)
    for node in ("ax", "ay", "az"):
        assert len(built.slots[built.node_index(node)]) == 4
        assert len(thesis.slots[thesis.node_index(node)]) == 3  # 2 sensors + forward (§4.4.4)
    assert len(thesis.slots[thesis.node_index("rx")]) == 2  # GPS still checked
    assert thesis.candidate_names == built.candidate_names


def test_fig24_env_ratios(tmp_path):
    report, _ = roc.fig24(tmp_path, quick=True, trials=TRIALS, pfas=(0.03,))
    assert {"thesis", "f_env_100", "f_env_10", "points"} <= set(report)
    assert report["f_env_100"]["env_force_sd"] == pytest.approx(2.16)
    assert report["f_env_10"]["env_force_sd"] == pytest.approx(21.6)
    assert report["f_env_10"]["lambda_ax"] < report["f_env_100"]["lambda_ax"]
    assert (tmp_path / "fig24.json").exists()


def test_fig27_ft_thresholds_and_keys(fig27_run):
    out, report, text = fig27_run
    on_disk = json.loads((out / "fig27.json").read_text())
    assert {"thesis", "scs", "ft", "ft_thresholds", "points"} <= set(on_disk)
    (t,) = on_disk["ft_thresholds"].values()
    bias = 8 * accel.BIAS_UNIT
    assert math.isfinite(t) and 0 < t < 3 * bias
    assert set(on_disk["ft_thresholds"]) == {"ax"}
    # SPEC §10.3: exact commands, simulated and modelled, by default
    assert (on_disk["setting"]["sigma_cmd_model"], on_disk["setting"]["sigma_cmd_sim"]) == (0, 0)
    for method in ("scs", "ft"):
        for trials in ("fresh", "tuning"):
            assert [p["ratio"] for p in on_disk[method][trials]] == [8.0]
    # SCS at node P(FA) 0.007: λ at ax is large at ratio 8, so it is rarely missed
    assert on_disk["scs"]["fresh"][0]["pmd"][0] <= 0.1
    # FT tuned on the tuning trials scores them at its tuned FOM (the x node is its only
    # finite threshold, so node FOM = system FOM)
    assert on_disk["ft"]["tuning"][0]["fom"][0] == pytest.approx(
        on_disk["ft"]["thresholds"]["ax"]["fom"], abs=1e-6
    )
    assert "FT thresholds" in text


def test_pfa_for_system_rate_recovers_independent_nodes():
    rng = np.random.default_rng(0)
    n, k = 40_000, 6
    dof = np.tile(np.array([1, 1, 2, 2, 3, 1]), (n, 1))
    stat = rng.chisquare(dof)
    p = fig27.pfa_for_system_rate(stat, dof, 0.05)
    assert p == pytest.approx(1 - 0.95 ** (1 / k), rel=0.08)
    rejects = (stat > chi2.isf(p, dof)).any(axis=1).mean()
    assert rejects == pytest.approx(0.05, abs=0.002)


def _bench(name):
    spec = importlib.util.spec_from_file_location(
        f"bench_{name}", ROOT / "benchmarks" / f"{name}.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("name", ["fig22", "fig24", "fig27"])
def test_benchmark_wrappers_pass_their_arguments(name, monkeypatch, capsys, tmp_path):
    import importlib

    study = importlib.import_module(f"scs_jax.studies.{'fig27' if name == 'fig27' else 'roc'}")

    mod = _bench(name)
    seen = {}

    def fake(out, **kwargs):
        seen.update(out=out, **kwargs)
        return {"ok": 1}, "TEXT"

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(study, name, fake)
    assert mod.main(["--quick", "--trials", "7", "--seed", "3", "--out", "somewhere"]) == 0
    assert seen == {"out": Path("somewhere"), "trials": 7, "seed": 3, "quick": True}
    assert "TEXT" in capsys.readouterr().out
    assert mod.main([]) == 0
    assert seen["out"] == Path("results") and seen["trials"] is None and not seen["quick"]
    assert (tmp_path / "results" / f"{name}.json").exists()
    with pytest.raises(SystemExit):
        mod.main(["--trials", "0"])
