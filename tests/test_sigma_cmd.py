"""SPEC §10.3's command read-back σ as two parameters: what the simulator draws (`cmd_sd`)
and what the model assumes (`cmd_model_sd`), and the sweep over the latter.

One quick sweep and one quick Fig. 20 are shared (module fixtures); every diagnosis here
uses the sweep's batch shapes (500 and 200 trials), so the file compiles few kernels.
"""

import importlib.util
import json

import jax
import numpy as np
import pytest

from scs_jax import _testing as testing
from scs_jax import cli
from scs_jax.apps.spacecraft import faults as F
from scs_jax.apps.spacecraft.model import spacecraft_model
from scs_jax.apps.spacecraft.params import SpacecraftParams, force_directions
from scs_jax.apps.spacecraft.simulator import simulate
from scs_jax.diagnosis import diagnose
from scs_jax.studies import fig20 as fig20_study
from scs_jax.studies import sigma_cmd as sd
from scs_jax.studies.accel import FIG22_BIAS, accel_node_sigmas
from scs_jax.studies.roc import fig22

HAS_MPL = importlib.util.find_spec("matplotlib") is not None
# fig20(quick=True, cmd_sds=(0.0,)) and fig22(quick=True, pfas=(0.007,)) before the two
# σ's were split (commit 450cb88), seed 0: the defaults must still give these.
FIG20_QUICK_FALSE_ALARMS = [6, 7, 14, 18, 27, 40, 48, 55, 54, 62, 64]
FIG20_QUICK_SLOPE = 13.495464362850967
FIG22_QUICK_AT_0007 = {  # imu: (P(FA), P(MD), correct isolation of detected, mean suspects)
    "mimu": (0.11, 0.0, 0.91, 7.34),
    "ln200": (0.11, 0.52, 0.8125, 6.9375),
}
SPAN = 100.0  # Ton − Toff, K


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("sigma_cmd")
    report, text = sd.sigma_cmd_sweep(out, quick=True)
    return out, report, text


@pytest.fixture(scope="module")
def f20():
    return fig20_study.fig20(None, quick=True, cmd_sds=(0.0,))[0]


def _trials(n: int = 200) -> F.Faults:
    """Nominal, thruster 5 stuck off, accel_x biased, thruster 2 stuck on: n trials."""
    q = n // 4
    return F.concat(
        F.no_fault(q),
        F.thruster_stuck_off(q, 5),
        F.sensor_bias(q, "accel_x", FIG22_BIAS),
        F.thruster_stuck_on(n - 3 * q, 2),
    )


@pytest.mark.parametrize("cmd_sd", [0.0, 0.05])
def test_cmd_model_sd_none_diagnoses_as_cmd_sd(cmd_sd):
    p = SpacecraftParams(cmd_sd=cmd_sd)
    q = p.replace(cmd_model_sd=cmd_sd)
    assert p.cmd_model_sd is None and p.model_cmd_sd == q.model_cmd_sd == cmd_sd
    a, b = spacecraft_model(p), spacecraft_model(q)
    np.testing.assert_array_equal(a.sensor_sigma, b.sensor_sigma)
    faults = _trials()
    sim_p = simulate(p, jax.random.key(3), faults.n_trials, faults)
    sim_q = simulate(q, jax.random.key(3), faults.n_trials, faults)
    np.testing.assert_array_equal(sim_p.readings, sim_q.readings)  # the simulator ignores it
    da = diagnose(a, sim_p.readings, pfa=0.01)
    db = diagnose(b, sim_q.readings, pfa=0.01)
    np.testing.assert_array_equal(da.detected, db.detected)
    np.testing.assert_array_equal(da.suspects, db.suspects)
    np.testing.assert_array_equal(da.nodes.statistic, db.nodes.statistic)
    assert 0 < int(np.sum(da.detected)) < faults.n_trials


def test_cmd_model_sd_is_validated_and_leaves_the_simulation_alone():
    for bad in (-0.1, float("nan"), "small", True):
        with pytest.raises(ValueError, match="cmd_model_sd"):
            SpacecraftParams(cmd_model_sd=bad)
    p = SpacecraftParams(cmd_model_sd=0.06)
    assert (p.cmd_sd, p.model_cmd_sd) == (0.0, 0.06)
    sim = simulate(p, jax.random.key(0), 8)
    np.testing.assert_array_equal(sim.readings[:, :11], 1.0)  # commands stay exact


@pytest.mark.parametrize("s", [0.02, 0.06])
def test_model_sigma_with_exact_commands_moves_the_command_node_by_s_squared(s):
    """c_i holds cmd_i (variance S²) and (T_i − Toff)/span (variance σ_T²/span² =
    0.0025): D_c = (cmd_i − (T_i − Toff)/span)² / (S² + 0.0025), so the node's variance
    grows by exactly S² over the exact-command model; T_i's test is the same number; the
    acceleration node's dynamics value by S² Σ (Fnom d_i)² / m²."""
    p0 = SpacecraftParams()
    ps = p0.replace(cmd_model_sd=s)
    m0, ms = spacecraft_model(p0), spacecraft_model(ps)
    cmd = [ms.sensor_names.index(f"cmd_{i}") for i in range(1, 12)]
    np.testing.assert_allclose(np.asarray(ms.sensor_sigma)[cmd] ** 2, s**2, rtol=1e-12)
    np.testing.assert_array_equal(np.asarray(m0.sensor_sigma)[cmd], 0.0)

    sim = simulate(p0, jax.random.key(1), 200)  # float32, the sweep's kernels
    r = np.asarray(sim.readings, dtype=np.float64)
    d0 = np.asarray(diagnose(m0, sim.readings, pfa=0.01).nodes.statistic)
    ds = np.asarray(diagnose(ms, sim.readings, pfa=0.01).nodes.statistic)
    v_temp = (p0.temp_sd / SPAN) ** 2
    for i in range(1, 12):
        c, t = ms.node_index(f"c{i}"), ms.node_index(f"T{i}")
        diff2 = (r[:, i - 1] - (r[:, 10 + i] - p0.temp_off) / SPAN) ** 2
        np.testing.assert_allclose(ds[:, c], diff2 / (s**2 + v_temp), rtol=1e-4, atol=1e-6)
        np.testing.assert_allclose(d0[:, c], diff2 / v_temp, rtol=1e-4, atol=1e-6)
        np.testing.assert_allclose(ds[:, t], ds[:, c], rtol=1e-4, atol=1e-6)
        # the node's variance, recovered from the two statistics: S² more
        big = diff2 > 1e-6  # float32: the ratio is noise where the difference is ~0
        ratio = d0[big, c].astype(float) / ds[big, c]
        np.testing.assert_allclose((ratio - 1) * v_temp, s**2, rtol=1e-3)

    # the model's σ at the acceleration node (the study's λ): forces from the command
    # reading, so each thruster adds S² (Fnom d)² to the dynamics' forward variance
    d = np.asarray(force_directions(p0))[:3, 0]
    f_var = np.sum(s**2 * (p0.thrust_nominal * d) ** 2 + (p0.thrust_sd * d) ** 2)
    want = np.sqrt(f_var + p0.env_force_sd**2) / p0.mass
    assert accel_node_sigmas(ps)[1] == pytest.approx(want, rel=1e-12)
    assert accel_node_sigmas(ps.replace(cmd_sd=0.3))[1] == pytest.approx(want, rel=1e-12)


def test_slope_se_by_hand():
    pts = [
        {"pfa": 0.001, "false_alarms": 10, "trials": 1000},
        {"pfa": 0.002, "false_alarms": 20, "trials": 1000},
    ]
    p1, p2 = 10.5 / 1001, 20.5 / 1001
    # OLS weights ±1 / (x2 − x1) = ±1000
    want = np.sqrt(1000**2 * (p1 * (1 - p1) + p2 * (1 - p2)) / 1000)
    assert testing.fig20._slope_se(pts) == pytest.approx(want, rel=1e-12)


def test_quick_sweep_writes_its_outputs(sweep):
    out, report, text = sweep
    saved = json.loads((out / "sigma_cmd.json").read_text())
    assert saved["study"] == "sigma_cmd"
    for key in ("thesis", "setting", "rows", "thesis_slope_within_ci", "runtime_s"):
        assert key in saved
    assert saved["thesis"]["fig20_slope"] == 2.9
    assert saved["thesis"]["system_pfa_at_0.007"] == pytest.approx(2.9 * 0.007 + 0.00015)
    assert saved["setting"]["sigmas_cmd_model"] == list(sd.SIGMA_CMD_QUICK)
    assert saved["setting"]["sigma_cmd_sim"] == 0.0
    assert saved["setting"]["isolation_trials"] == [100, 100]
    assert [r["sigma_cmd_model"] for r in saved["rows"]] == [0.0, 0.06]
    for row in saved["rows"]:
        f = row["fig20"]
        for key in ("slope", "intercept", "r2", "slope_se", "slope_ci", "points"):
            assert key in f
        assert f["slope_ci"] == pytest.approx(
            [f["slope"] - 1.96 * f["slope_se"], f["slope"] + 1.96 * f["slope_se"]]
        )
        assert len(f["points"]) == len(fig20_study.FIG20_PFAS)
        assert all(p["trials"] == 500 for p in f["points"])
        sp = row["system_pfa"]
        assert sp["node_pfa"] == 0.007 and sp["ci"][0] <= sp["value"] <= sp["ci"][1]
        iso = row["isolation"]
        assert iso["trials"] == {"nominal": 100, "faulty": 100}
        for key in ("pfa", "pmd", "correct_isolation_detected", "correct_isolation_all"):
            assert len(iso[key]) == 3 and iso[key][1] <= iso[key][0] <= iso[key][2]
        assert 1 <= iso["mean_suspects"] <= 46
    lines = (out / "sigma_cmd.csv").read_text().splitlines()
    assert lines[0].startswith("sigma_cmd_model,sigma_cmd_sim,slope,slope_se")
    assert len(lines) == 3
    assert (out / "sigma_cmd.png").exists() == HAS_MPL
    assert not (out / "sigma_cmd.partial.json").exists()
    assert "model σ_cmd" in text and "thesis: slope 2.9" in text


def test_quick_sweep_at_zero_is_fig20_and_fig22(sweep, f20):
    """S = 0 draws fig20's trials (same seeds) and fig22's MIMU trials at node P(FA) 0.007."""
    row0 = sweep[1]["rows"][0]
    assert row0["fig20"]["slope"] == f20["slope"] == pytest.approx(FIG20_QUICK_SLOPE, rel=1e-12)
    assert [p["false_alarms"] for p in row0["fig20"]["points"]] == FIG20_QUICK_FALSE_ALARMS
    at = next(p for p in f20["points"] if p["pfa"] == 0.007)
    assert row0["system_pfa"]["value"] == at["system_pfa"] == 55 / 500
    iso = row0["isolation"]
    pfa, pmd, correct, suspects = FIG22_QUICK_AT_0007["mimu"]
    assert (iso["pfa"][0], iso["pmd"][0]) == (pfa, pmd)
    assert iso["correct_isolation_detected"][0] == correct
    assert iso["mean_suspects"] == pytest.approx(suspects)


def test_quick_sweep_model_sigma_lowers_the_slope(sweep):
    """The 11 thruster tests see S² + 0.0025 assumed against 0.0025 drawn: at S = 0.06
    they scarcely fire, and the slope falls from ≈ 14 to ≈ 3 (500 trials per point)."""
    r0, r6 = sweep[1]["rows"]
    assert r0["fig20"]["slope_ci"][0] > 10 and r6["fig20"]["slope_ci"][1] < 6
    assert r0["fig20"]["slope"] - r6["fig20"]["slope"] > 7
    assert r6["system_pfa"]["value"] < r0["system_pfa"]["value"] / 2
    assert sweep[1]["thesis_slope_within_ci"] == [
        r["sigma_cmd_model"]
        for r in (r0, r6)
        if r["fig20"]["slope_ci"][0] <= 2.9 <= r["fig20"]["slope_ci"][1]
    ]
    assert 0.0 not in sweep[1]["thesis_slope_within_ci"]


def test_sweep_resumes_from_its_partial_file(sweep, tmp_path, monkeypatch):
    _, report, _ = sweep
    row = report["rows"][0]
    setting = {**report["setting"], "sigmas_cmd_model": [0.0]}
    partial = tmp_path / "sigma_cmd.partial.json"
    partial.write_text(json.dumps({"setting": setting, "done": {"0.0": row}}))

    def fail(*args, **kwargs):
        raise AssertionError("a finished S was recomputed")

    monkeypatch.setattr(sd, "_sigma_cmd_point", fail)
    again, _ = sd.sigma_cmd_sweep(tmp_path, quick=True, sigmas=(0.0,))
    assert again["rows"] == [row]
    assert not partial.exists()


def test_fig20_defaults_equal_explicit_zeros_and_model_sigma_alone(sweep, f20):
    explicit, text = fig20_study.fig20(
        None, quick=True, cmd_sds=(0.0,), sigma_cmd_model=0, sigma_cmd_sim=0
    )
    assert f20["sigma_cmd_model"] == f20["sigma_cmd_sim"] == f20["cmd_sd"] == 0.0
    assert f20["prediction"]["valid"]
    for key in ("slope", "intercept", "r2", "slope_se"):
        assert explicit[key] == f20[key]
    strip = lambda pts: [{k: v for k, v in p.items() if k != "runtime_s"} for p in pts]  # noqa: E731
    assert strip(explicit["points"]) == strip(f20["points"])
    assert explicit["sensitivity"] == f20["sensitivity"]
    # the model's σ alone: the sweep's row, on the same trials
    alone, text = fig20_study.fig20(None, quick=True, cmd_sds=(0.0,), sigma_cmd_model=0.06)
    assert not alone["prediction"]["valid"]
    assert alone["slope"] == sweep[1]["rows"][1]["fig20"]["slope"]
    assert alone["sensitivity"][0]["slope"] == f20["slope"]  # the matched series stays
    assert "simulated 0, modelled 0.06" in text


def test_fig22_defaults_equal_explicit_zeros_and_the_previous_numbers():
    default, _ = fig22(None, quick=True, pfas=(0.007,))
    explicit, _ = fig22(None, quick=True, pfas=(0.007,), sigma_cmd_model=0.0, sigma_cmd_sim=0.0)
    assert default["setting"]["sigma_cmd_model"] == default["setting"]["sigma_cmd_sim"] == 0.0
    keys = ("pfa", "pmd", "correct_isolation_detected", "correct_isolation_all", "mean_suspects")
    for a, b in zip(default["points"], explicit["points"], strict=True):
        assert {k: a[k] for k in keys} == {k: b[k] for k in keys}
        pfa, pmd, correct, suspects = FIG22_QUICK_AT_0007[a["imu"]]
        assert (a["pfa"][0], a["pmd"][0]) == (pfa, pmd)
        assert a["correct_isolation_detected"][0] == correct
        assert a["mean_suspects"] == pytest.approx(suspects)
    assert default["diagnostics"] == explicit["diagnostics"]


def test_cli_passes_the_command_sigmas(monkeypatch, tmp_path, capsys):
    seen = {}

    def fake(name):
        def study(out, **kwargs):
            seen[name] = kwargs
            return {"study": name}, f"ran {name}"

        return study

    monkeypatch.setattr(cli, "study", fake)
    monkeypatch.setattr("scs_jax.jaxconfig.configure", lambda *a, **k: None)
    argv = ["reproduce", "fig22", "--out", str(tmp_path), "--sigma-cmd-model", "0.06"]
    assert cli.main(argv) == 0
    assert seen["fig22"] == {"trials": None, "seed": 0, "quick": False, "sigma_cmd_model": 0.06}
    assert cli.main(["reproduce", "sigma-cmd", "--quick", "--out", str(tmp_path)]) == 0
    assert seen["sigma-cmd"]["quick"] and "sigma_cmd_model" not in seen["sigma-cmd"]
    assert json.loads((tmp_path / "sigma_cmd.json").read_text()) == {"study": "sigma-cmd"}
    for argv in (["fig21", "--sigma-cmd-sim", "0.1"], ["fig20", "--sigma-cmd-model", "-1"]):
        with pytest.raises(SystemExit) as exit_:
            cli.main(["reproduce", *argv])
        assert exit_.value.code == 2
    assert "not to fig21" in capsys.readouterr().err
