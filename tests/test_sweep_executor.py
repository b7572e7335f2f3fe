"""`montecarlo.sweep(executor=...)`: points run in a concurrent.futures.Executor (a thread
or process pool, a Dask cluster), results written here: same records, resumable."""

import concurrent.futures
import json
import multiprocessing

import pytest

from scs_jax.montecarlo import sweep


def _square(point):
    return {"y": point["x"] ** 2}


def _fails_at_3(point):
    if point["x"] == 3:
        raise RuntimeError("point 3 fails")
    return {"y": point["x"] ** 2}


POINTS = [{"x": x} for x in range(8)]


def test_sweep_executor_equals_serial(tmp_path):
    serial = sweep(POINTS, _square, tmp_path / "a.jsonl", progress=False)
    with concurrent.futures.ThreadPoolExecutor(3) as pool:
        parallel = sweep(POINTS, _square, tmp_path / "b.jsonl", progress=False, executor=pool)
    assert parallel == serial
    lines = [json.loads(s) for s in (tmp_path / "b.jsonl").read_text().splitlines()]
    assert sorted(r["point"]["x"] for r in lines) == list(range(8))  # each point once
    with concurrent.futures.ThreadPoolExecutor(2) as pool:  # no file
        assert sweep(POINTS, _square, None, progress=False, executor=pool) == serial


def test_sweep_executor_resumes_and_keeps_finished_points(tmp_path):
    path = tmp_path / "s.jsonl"
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        with pytest.raises(RuntimeError, match="point 3 fails"):
            sweep(POINTS, _fails_at_3, path, progress=False, executor=pool)
    kept = {json.loads(s)["point"]["x"] for s in path.read_text().splitlines()}
    assert {0, 1, 2} <= kept and 3 not in kept
    calls = []

    def counted(point):
        calls.append(point["x"])
        return _square(point)

    with concurrent.futures.ThreadPoolExecutor(2) as pool:
        out = sweep(POINTS, counted, path, progress=False, executor=pool)
    assert [r["result"]["y"] for r in out] == [x * x for x in range(8)]
    assert sorted(calls) == sorted(set(range(8)) - kept)  # finished points not redone


def test_sweep_executor_process_pool(tmp_path):
    # spawn, not fork: forking a process that runs JAX's threads can deadlock (JAX warns)
    ctx = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(2, mp_context=ctx) as pool:
        out = sweep(POINTS[:4], _square, tmp_path / "p.jsonl", progress=False, executor=pool)
    assert [r["result"]["y"] for r in out] == [0, 1, 4, 9]


# Behind SCS_SLOW: full-suite runs aborted inside XLA compiles after this test had run
# (a Dask LocalCluster in the test process leaves threads and GC hooks behind); alone
# it passes (`SCS_SLOW=1 pytest tests/test_sweep_executor.py`).
@pytest.mark.slow
def test_sweep_executor_dask_local_cluster(tmp_path):
    distributed = pytest.importorskip("distributed")
    with (
        distributed.LocalCluster(
            n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        out = sweep(
            POINTS, _square, tmp_path / "d.jsonl", progress=False, executor=client.get_executor()
        )
    assert [r["result"]["y"] for r in out] == [x * x for x in range(8)]


def test_sweep_executor_bad():
    with pytest.raises(TypeError, match="executor must be a concurrent.futures.Executor"):
        sweep(POINTS, _square, None, executor="pool")
