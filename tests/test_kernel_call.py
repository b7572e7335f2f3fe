"""`runtime.in_threads`: blocks of trials dispatched from several threads give the
same results, in order, as one thread; the caller's context holds in the workers."""

import contextvars
import threading

import numpy as np
import pytest

from scs_jax import diagnosis as engine
from scs_jax import runtime
from scs_jax._testing import kernel_call, one_pass
from scs_jax.examples import adder_gains, adder_gains_readings
from scs_jax.suspensions import candidate_masks

_tag = contextvars.ContextVar("tag", default="unset")


def _adder_trials(n, *, seed, biased, missing):
    """[n, 5] noisy adder-example readings: sensor biased[0] off by +1 in a share
    biased[1] of the trials, sensor missing[0] NaN in a share missing[1]."""
    rng = np.random.default_rng(seed)
    r = adder_gains_readings(10.0).repeat(n, 0) + rng.normal(0, 0.1, (n, 5))
    r[rng.random(n) < biased[1], biased[0]] += 1.0
    r[rng.random(n) < missing[1], missing[0]] = np.nan
    return r


def _assert_same(a, b):
    np.testing.assert_array_equal(np.asarray(a.suspects), np.asarray(b.suspects))
    np.testing.assert_array_equal(np.asarray(a.nodes.reject), np.asarray(b.nodes.reject))
    np.testing.assert_array_equal(np.asarray(a.nodes.estimate), np.asarray(b.nodes.estimate))


def test_in_threads_keeps_order_and_context(monkeypatch):
    monkeypatch.setattr(runtime, "THREADS", 3)
    seen = []

    def fn(x):
        seen.append((x, threading.current_thread().name, _tag.get()))
        return x * x

    token = _tag.set("caller")
    try:
        out = runtime.in_threads(fn, range(12))
    finally:
        _tag.reset(token)
    assert out == [x * x for x in range(12)]
    names = {x: name for x, name, _ in seen}
    # Every third item here (the first, which may compile, among them), the others in
    # the two workers.
    here = threading.current_thread().name
    assert all((names[x] == here) == (x % 3 == 0) for x in range(12)), names
    assert all(names[x].startswith("scs_jax") for x in range(12) if x % 3)
    assert {tag for _, _, tag in seen} == {"caller"}


def test_in_threads_raises_a_worker_error(monkeypatch):
    monkeypatch.setattr(runtime, "THREADS", 2)

    def fn(x):
        if x == 3:
            raise ValueError("block 3")
        return x

    with pytest.raises(ValueError, match="block 3"):
        runtime.in_threads(fn, range(5))


def test_threads_default_and_override(monkeypatch):
    monkeypatch.setattr(runtime, "THREADS", None)
    assert runtime.threads() >= 1  # the CPU cores here (tests run on the CPU)
    monkeypatch.setattr(runtime, "THREADS", 0)
    assert runtime.threads() == 1


@pytest.mark.parametrize("candidates", ["singles", "pairs"])
def test_diagnose_in_threads_equals_one_thread(monkeypatch, candidates):
    # 9,000 trials: three blocks of 4,096 on this model; NaNs give two schedules.
    model = adder_gains(sigma=0.1)
    n = 9000
    r = _adder_trials(n, seed=5, biased=(4, 0.2), missing=(2, 0.05))
    real, sizes = runtime.in_threads, []

    def spy(fn, items):
        items = list(items)
        sizes.append(len(items))
        return real(fn, items)

    monkeypatch.setattr(runtime, "in_threads", spy)
    runs = []
    for k in (1, 2):
        monkeypatch.setattr(runtime, "THREADS", k)
        runs.append(engine.diagnose(model, r, pfa=0.01, candidates=candidates))
    a, b = runs
    assert max(sizes) >= 3  # several blocks: the workers ran some
    assert 0 < int(np.sum(a.detected)) < n and np.any(a.suspects)
    _assert_same(a, b)


def test_in_background_returns_raises_and_keeps_context():
    def fn(x):
        return x, _tag.get(), threading.current_thread().name

    token = _tag.set("caller")
    try:
        ok = runtime.in_background(fn, 7)
        bad = runtime.in_background(lambda: 1 / 0)
    finally:
        _tag.reset(token)
    assert ok.result(timeout=30) == (7, "caller", "scs_jax-compile")
    with pytest.raises(ZeroDivisionError):
        bad.result(timeout=30)


@pytest.mark.parametrize("per_trial", [False, True])
def test_pairs_isolation_kernel_compiles_ahead_once(monkeypatch, per_trial):
    # With pairs, diagnose detects, then isolates the detected trials: the isolation
    # kernel compiles on its own thread meanwhile, and is not compiled again when called.
    model = adder_gains(sigma=0.1)
    n = 600
    r = _adder_trials(n, seed=9, biased=(1, 0.3), missing=(3, 0.1))
    _, masks = candidate_masks(model, "pairs")
    parts = [rows for rows, _ in one_pass._parts(model, r, masks) if rows.size]
    real, threads = kernel_call.compile_ahead, []

    def spy(*args):
        threads.append(threading.current_thread().name)
        return real(*args)

    monkeypatch.setattr(kernel_call, "compile_ahead", spy)
    # Per-trial params travel in the kernel's arguments: the same signature ahead.
    params = {"gain_1": {"k": np.full(n, 2.0)}} if per_trial else None
    kernel_call._jitted_cpu.clear_cache()
    a = engine.diagnose(model, r, pfa=0.01, candidates="pairs", params=params)
    assert threads == ["scs_jax-compile"] * len(parts)
    # A detection kernel and an isolation kernel per schedule, each compiled once.
    assert kernel_call._jitted_cpu._cache_size() == 1 + len(parts)
    assert 0 < int(np.sum(a.detected)) < n and np.any(a.suspects)

    monkeypatch.setattr(one_pass.OnePass, "compile_isolation", lambda self, *a, **k: None)
    b = engine.diagnose(model, r, pfa=0.01, candidates="pairs", params=params)
    _assert_same(a, b)


def test_gc_paused_nests_and_restores_the_collector():
    import gc

    assert gc.isenabled()
    with runtime.gc_paused():
        assert not gc.isenabled()
        with runtime.gc_paused():  # nested (or another thread's): the last one ends it
            assert not gc.isenabled()
        assert not gc.isenabled()
    assert gc.isenabled()
    gc.disable()  # a caller that runs without the collector keeps it off
    try:
        with runtime.gc_paused():
            pass
        assert not gc.isenabled()
    finally:
        gc.enable()


def test_gc_paused_during_a_diagnose_call_only(monkeypatch):
    import gc

    seen = []
    real = kernel_call.run

    def spy(*args):
        seen.append(gc.isenabled())
        return real(*args)

    monkeypatch.setattr(kernel_call, "run", spy)
    engine.diagnose(adder_gains(sigma=0.1), adder_gains_readings(10.0).repeat(3, 0), pfa=0.01)
    assert seen and not any(seen) and gc.isenabled()
