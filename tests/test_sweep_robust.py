"""Resumable sweeps under faults (issue #16): a sweep killed at any byte or moment keeps
every finished point and reruns cleanly, points match by value, results are made JSON
(or refused by name without losing the others), two processes share one file."""

import json
import os
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from scs_jax.montecarlo import sweep

POINTS = [{"i": i, "x": i / 7} for i in range(5)]


def _evaluate_counting(calls):
    def evaluate(point):
        calls.append(point["i"])
        return {"y": point["x"] ** 2}

    return evaluate


def _lines(path):
    return [json.loads(x) for x in Path(path).read_text().splitlines()]


def test_cut_at_every_byte_keeps_finished_points_and_reruns(tmp_path):
    full_path = tmp_path / "full.jsonl"
    full = sweep(POINTS, _evaluate_counting([]), full_path, progress=False)
    data = full_path.read_bytes()
    ends = [i + 1 for i, b in enumerate(data) if b == ord("\n")]
    path = tmp_path / "cut.jsonl"
    for cut in range(len(data) + 1):
        path.write_bytes(data[:cut])
        whole = sum(e <= cut for e in ends)  # lines with their newline
        # A last line cut just before its newline is complete: it is kept.
        kept = whole + (cut + 1 in ends)
        calls = []
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            records = sweep(POINTS, _evaluate_counting(calls), path, progress=False)
        assert records == full, cut
        assert calls == [p["i"] for p in POINTS[kept:]], cut
        lines = _lines(path)
        assert [r["point"]["i"] for r in lines] == [p["i"] for p in POINTS], cut
        torn = cut not in [0, *ends] and cut + 1 not in ends
        assert len(caught) == torn, cut
        if torn:
            assert "torn last line" in str(caught[0].message)
        calls.clear()
        assert sweep(POINTS, _evaluate_counting(calls), path, progress=False) == full
        assert calls == []


def test_a_last_line_without_newline_is_completed_not_appended_onto(tmp_path):
    path = tmp_path / "s.jsonl"
    sweep(POINTS[:2], _evaluate_counting([]), path, progress=False)
    path.write_bytes(path.read_bytes()[:-1])  # the newline lost
    sweep(POINTS[:3], _evaluate_counting([]), path, progress=False)
    calls = []
    sweep(POINTS, _evaluate_counting(calls), path, progress=False)
    assert calls == [3, 4]
    assert [r["point"]["i"] for r in _lines(path)] == [0, 1, 2, 3, 4]


def test_a_corrupt_inner_line_names_the_line(tmp_path):
    path = tmp_path / "s.jsonl"
    sweep(POINTS[:2], _evaluate_counting([]), path, progress=False)
    first, second = path.read_text().splitlines()
    path.write_text(first + "\n" + second + second + "\n")  # what the old bug wrote
    with pytest.raises(ValueError, match=r"s\.jsonl, line 2, is not a sweep record"):
        sweep(POINTS, _evaluate_counting([]), path, progress=False)


def test_numpy_and_python_points_are_the_same_point(tmp_path):
    path = tmp_path / "s.jsonl"

    def evaluate(point):
        return {"n": int(point["n"])}

    numpy_points = [
        {"n": np.int64(k), "x": np.float64(k / 4), "v": np.array([k, 1])} for k in range(3)
    ]
    first = sweep(numpy_points, evaluate, path, progress=False)
    calls = []

    def counting(point):
        calls.append(point)
        return evaluate(point)

    python_points = [{"n": k, "x": k / 4, "v": (k, 1.0)} for k in range(3)]
    again = sweep(python_points, counting, path, progress=False)
    assert calls == []
    assert again == first
    assert len(_lines(path)) == 3
    assert first[1]["point"] == {"n": 1, "x": 0.25, "v": [1, 1]}


def test_numpy_results_are_written_as_json(tmp_path):
    path = tmp_path / "s.jsonl"

    def evaluate(point):
        return {
            "arr": np.arange(3) * point["i"],
            "f32": np.float32(0.5),
            "jax": jnp.ones(2),
            "flag": np.bool_(True),
            "nested": {"t": (np.int32(1), 2.0)},
        }

    fresh = sweep(POINTS[:2], evaluate, path, progress=False)
    assert fresh[1]["result"] == {
        "arr": [0, 1, 2],
        "f32": 0.5,
        "jax": [1.0, 1.0],
        "flag": True,
        "nested": {"t": [1, 2.0]},
    }
    assert sweep(POINTS[:2], evaluate, path, progress=False) == fresh
    assert _lines(path) == fresh


def test_a_result_json_cannot_hold_names_the_point_and_keeps_the_others(tmp_path):
    path = tmp_path / "s.jsonl"

    def bad_at_2(point):
        if point["i"] == 2:
            return {"y": {1, 2}}
        return {"y": point["x"]}

    with pytest.raises(TypeError, match=r"point \{'i': 2, .*result\['y'\] is set"):
        sweep(POINTS, bad_at_2, path, progress=False)
    assert [r["point"]["i"] for r in _lines(path)] == [0, 1]
    calls = []
    sweep(POINTS, _evaluate_counting(calls), path, progress=False)
    assert calls == [2, 3, 4]

    with pytest.raises(TypeError, match=r"evaluate\(\{'i': 0.*returned list, not a dict"):
        sweep(POINTS, lambda p: [1], tmp_path / "t.jsonl", progress=False)
    with pytest.raises(TypeError, match=r"result has key 1 \(int\)"):
        sweep(POINTS, lambda p: {1: 2}, None, progress=False)


# --------------------------------------------------------------- processes: kill, share

_DRIVER = textwrap.dedent(
    """
    import json, os, random, signal, sys, time, warnings
    from pathlib import Path
    import numpy as np
    from scs_jax.montecarlo import sweep

    out, what = Path(sys.argv[1]), sys.argv[2]
    POINTS = [{"i": np.int64(i), "x": i / 7} for i in range(int(sys.argv[3]))]
    PAD = "x" * 5_000  # long lines: a kill can land inside a write

    def evaluate(point):
        time.sleep(0.002)
        fd = os.open(out / "evals.log", os.O_WRONLY | os.O_APPEND | os.O_CREAT)
        os.write(fd, f"{os.environ['ROUND']} {point['i']}\\n".encode())
        os.close(fd)
        return {"y": np.float64(point["x"]) ** 2, "arr": np.arange(2) * point["i"], "pad": PAD}

    def child(rnd, start=None):
        os.environ["ROUND"] = str(rnd)
        code = 1
        try:
            while start is not None and time.time() < start:
                pass
            sweep(POINTS, evaluate, out / "sweep.jsonl", progress=False)
            code = 0
        finally:
            os._exit(code)

    def on_file():
        # The points finished so far: complete lines, and a last line lacking only \\n.
        data = (out / "sweep.jsonl").read_bytes() if (out / "sweep.jsonl").exists() else b""
        done = []
        for line in data.split(b"\\n"):
            try:
                done.append(json.loads(line)["point"]["i"])
            except ValueError:
                pass
        return done

    report = {"kills": 0, "torn": 0, "lost": [], "duplicated": [], "redone": []}
    if what == "kill":
        rng = random.Random(0)
        for rnd in range(30):
            before = on_file()
            pid = os.fork()
            if pid == 0:
                child(rnd)
            time.sleep(rng.uniform(0.0, 0.04))
            os.kill(pid, signal.SIGKILL)
            _, status = os.waitpid(pid, 0)
            report["kills"] += os.WIFSIGNALED(status)
            after = on_file()
            data = (out / "sweep.jsonl").read_bytes() if rnd % 3 == 2 else b""
            if data.count(b"\\n") > 1:  # as if killed inside the last write: tear it
                start = data.rstrip(b"\\n").rfind(b"\\n") + 1
                (out / "sweep.jsonl").write_bytes(data[: rng.randrange(start + 1, len(data))])
                report["torn"] += 1
                before = [i for i in before if i in on_file()]
                after = on_file()
            report["lost"] += sorted(set(before) - set(after))
            report["duplicated"] += sorted({i for i in after if after.count(i) > 1})
            evals = (out / "evals.log").read_text().split() if (out / "evals.log").exists() else []
            redone = {int(i) for r, i in zip(evals[::2], evals[1::2]) if int(r) == rnd}
            report["redone"] += sorted(redone & set(before))
        os.environ["ROUND"] = "final"
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            records = sweep(POINTS, evaluate, out / "sweep.jsonl", progress=False)
        report["final_warnings"] = len(caught)
    else:
        for rnd in range(3):
            (out / "sweep.jsonl").unlink(missing_ok=True)
            (out / "evals.log").unlink(missing_ok=True)
            start = time.time() + 0.2
            pids = [os.fork() or child(rnd, start) for _ in range(2)]
            codes = [os.waitpid(pid, 0)[1] for pid in pids]
            evals = (out / "evals.log").read_text().split()
            report.setdefault("codes", []).append(codes)
            report.setdefault("evaluations", []).append(len(evals) // 2)
            report.setdefault("distinct", []).append(len(set(evals[1::2])))
            report["duplicated"] += [i for i in set(on_file()) if on_file().count(i) > 1]
        os.environ["ROUND"] = "final"
        records = sweep(POINTS, evaluate, out / "sweep.jsonl", progress=False)
    report["lines"] = on_file()
    report["records_ok"] = [r["point"]["i"] for r in records] == list(range(len(POINTS))) and all(
        r["result"]["y"] == (i / 7) ** 2 and r["result"]["arr"] == [0, i]
        for i, r in enumerate(records)
    )
    print(json.dumps(report))
    """
)


def _drive(tmp_path, what, n_points):
    script = tmp_path / "driver.py"
    script.write_text(_DRIVER)
    proc = subprocess.run(
        [sys.executable, str(script), str(tmp_path), what, str(n_points)],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "JAX_PLATFORMS": "cpu"},
    )
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.splitlines()[-1]), proc.stderr


def test_sweep_killed_at_random_moments_loses_and_duplicates_nothing(tmp_path):
    n = 150
    report, stderr = _drive(tmp_path, "kill", n)
    assert report["kills"] >= 20
    assert report["torn"] >= 5 and "torn last line" in stderr  # repaired by the rerun
    assert report["lost"] == []  # a point on file stays on file
    assert report["duplicated"] == []
    assert report["redone"] == []  # a finished point is never evaluated again
    assert report["lines"] == list(range(n))  # after the final rerun: each point once
    assert report["records_ok"]


def test_two_processes_share_one_file(tmp_path):
    n = 40
    report, _ = _drive(tmp_path, "share", n)
    assert report["codes"] == [[0, 0]] * 3
    assert report["evaluations"] == [n] * 3  # each point evaluated by one process, once
    assert report["distinct"] == [n] * 3
    assert report["duplicated"] == []
    assert sorted(report["lines"]) == list(range(n))  # in the order they finished
    assert report["records_ok"]
