"""Trials sharded over 4 (forced host) devices diagnose exactly as on one device."""

import os
import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent("""
    import jax, numpy as np
    assert jax.device_count() == 4, jax.devices()
    from scs_jax import diagnose
    from scs_jax.examples import adder_gains, adder_gains_readings
    model = adder_gains(sigma=0.1)
    rng = np.random.default_rng(0)
    r = adder_gains_readings(10.0).repeat(128, 0) + rng.normal(0, 0.1, (128, 5))
    r[::2, 4] += 1.0
    r[::5, 1] = np.nan
    one = diagnose(model, r, pfa=0.01, chunk=64)
    four = diagnose(model, r, pfa=0.01, chunk=64, devices=jax.devices())
    assert len(four.nodes.statistic.sharding.device_set) == 4
    np.testing.assert_array_equal(one.suspects, four.suspects)
    np.testing.assert_array_equal(one.nodes.statistic, four.nodes.statistic)
    # The lane-layout kernels: detection from 1024 trials, planned isolation with pairs.
    big = np.tile(r, (16, 1))
    kw = dict(pfa=0.01, method="planned", chunk=1024, candidates="pairs")
    one_p = diagnose(model, big, **kw)
    four_p = diagnose(model, big, devices=jax.devices(), **kw)
    np.testing.assert_array_equal(one_p.suspects, four_p.suspects)
    np.testing.assert_array_equal(one_p.nodes.statistic, four_p.nodes.statistic)
    np.testing.assert_array_equal(one_p.suspects[:128, :len(one.candidate_names)], one.suspects)
    print("OK", int(np.sum(one.detected)))
""")


@pytest.mark.slow  # ~50 s: a subprocess compiling every kernel for 4 devices
def test_sharded_equals_unsharded():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4")
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=900
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.startswith("OK") and int(out.stdout.split()[1]) >= 60
