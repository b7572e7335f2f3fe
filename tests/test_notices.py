"""Compile notices (`scs_jax.notices`) and the persistent cache on by default
(`scs_jax.jaxconfig.default_cache`)."""

import itertools
import os
import subprocess
import sys
import time

import jax
import numpy as np
import pytest

import scs_jax as scs
from scs_jax import jaxconfig, montecarlo, notices
from scs_jax._testing import inputs

NOTICE = "scs_jax: compiling"
_keys = itertools.count()


def _key():
    return ("test_notices", next(_keys))


def test_a_slow_first_call_prints_one_notice_and_a_second_call_none(capsys):
    key = _key()
    with notices.compiling(key, "the test kernel", delay=0.05):
        time.sleep(0.4)
    err = capsys.readouterr().err
    assert err.count(NOTICE) == 1 and "the test kernel" in err
    with notices.compiling(key, "the test kernel", delay=0.05):
        time.sleep(0.4)
    assert capsys.readouterr().err == ""


def test_a_quick_call_quiet_blocks_and_disabled_notices_print_nothing(capsys, monkeypatch):
    with notices.compiling(_key(), "quick", delay=0.3):
        pass
    time.sleep(0.5)  # the timer was cancelled, not merely late
    with notices.quiet(), notices.compiling(_key(), "quiet", delay=0.01):
        time.sleep(0.2)
    monkeypatch.setattr(notices, "_enabled", False)
    with notices.compiling(_key(), "off", delay=0.01):
        time.sleep(0.2)
    assert capsys.readouterr().err == ""


def _model(gain):
    return scs.Model(
        components=[scs.Gain("pump", "power", "flow", k=gain)],
        sensors=[
            scs.Sensor("pm", "power", 0.05),
            scs.Sensor("fm", "flow", 0.1),
            scs.Sensor("fm2", "flow", 0.1),
        ],
    ).build()


def test_diagnose_notes_its_first_detection_and_isolation(capsys, monkeypatch):
    monkeypatch.setattr(notices, "DELAY", 0.0)  # every first call counts as long
    model = _model(2.0)
    z = np.tile([1.0, 2.0, 2.0], (8, 1))
    z[:4, 1] += 1.0
    scs.diagnose(model, z, pfa=0.01)  # singles: one kernel detects and isolates
    time.sleep(0.2)
    assert "the diagnosis kernel for this model" in capsys.readouterr().err
    scs.diagnose(model, z, pfa=0.01, candidates="pairs")  # pairs: two kernels
    time.sleep(0.2)
    err = capsys.readouterr().err
    assert "the detection kernel" in err and "the isolation kernel" in err
    scs.diagnose(model, z, pfa=0.01)  # same model and shapes: no notice
    time.sleep(0.2)
    assert NOTICE not in capsys.readouterr().err


def test_monte_carlo_leaves_the_notice_to_its_progress_bar(capsys, monkeypatch):
    monkeypatch.setattr(notices, "DELAY", 0.0)
    model = _model(3.0)

    def sample(keys, index):
        z = np.tile([1.0, 3.0, 3.0], (len(index), 1))
        return montecarlo.Trials(z, np.zeros((len(index), 4), bool))

    montecarlo.run(model, sample, 16, chunk_size=16, progress=False)
    time.sleep(0.2)
    assert NOTICE not in capsys.readouterr().err


@pytest.fixture
def no_cache_dir(monkeypatch):
    """This process as if JAX had no cache directory and scs_jax had not defaulted one."""
    saved = jax.config.jax_compilation_cache_dir
    jax.config.update("jax_compilation_cache_dir", None)
    monkeypatch.setattr(jaxconfig, "_defaulted", False)
    monkeypatch.delenv("SCS_JAX_CACHE", raising=False)
    yield monkeypatch
    jax.config.update("jax_compilation_cache_dir", saved)


def test_the_cache_is_on_by_default_with_an_opt_out_and_a_location(no_cache_dir, tmp_path):
    no_cache_dir.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    for env, expected in [
        (None, str(tmp_path / "xdg" / "scs_jax" / "jax")),
        (str(tmp_path / "mine"), str(tmp_path / "mine")),
        ("0", None),
        ("off", None),
    ]:
        jax.config.update("jax_compilation_cache_dir", None)
        no_cache_dir.setattr(jaxconfig, "_defaulted", False)
        if env is not None:
            no_cache_dir.setenv("SCS_JAX_CACHE", env)
        jaxconfig.default_cache()
        assert jax.config.jax_compilation_cache_dir == expected, env
        jaxconfig.default_cache()  # once per process: a second call changes nothing
        assert jax.config.jax_compilation_cache_dir == expected, env


def test_a_cache_jax_already_has_is_left_alone(no_cache_dir, tmp_path):
    jax.config.update("jax_compilation_cache_dir", str(tmp_path / "jax"))
    no_cache_dir.setenv("SCS_JAX_CACHE", str(tmp_path / "other"))
    jaxconfig.default_cache()
    assert jax.config.jax_compilation_cache_dir == str(tmp_path / "jax")


def test_import_changes_no_jax_setting():
    code = "import jax, scs_jax\nprint(jax.config.jax_compilation_cache_dir)"
    env = {k: v for k, v in os.environ.items() if not k.startswith(("JAX_", "SCS_JAX_"))}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[-1] == "None"


def test_diagnose_detect_and_diagnose_series_default_the_cache(monkeypatch):
    calls = []
    monkeypatch.setattr(inputs, "default_cache", lambda: calls.append(1))
    model = _model(2.0)  # compiled by an earlier test in this file, or now
    z = np.tile([1.0, 2.0, 2.0], (8, 1))
    scs.diagnose(model, z, pfa=0.01)
    scs.detect(model, z, pfa=0.01)
    scs.diagnose_series(model, z[:, None], pfa=0.01)
    assert len(calls) == 3
