"""The README's example runs and says what the README says."""

import re
from pathlib import Path

import numpy as np


def test_readme_example_runs_and_isolates_as_documented():
    text = (Path(__file__).parents[1] / "README.md").read_text()
    code = re.search(r"```python\n(.*?)```", text, re.S).group(1)
    ns: dict = {}
    exec(compile(code, "README.md", "exec"), ns)
    result = ns["result"]
    assert result.suspect_names(0) == ["valve", "mixer", "bypass_meter", "total_meter"]
    assert np.all(result.detected[:100])
    assert result.suspects.shape == (1000, 7) and result.nodes.statistic.shape == (1000, 5)
    assert 0.0 < float(np.mean(result.detected[110:])) < 0.05  # ≈ node P(FA) × tested nodes


def test_readme_global_mode_example_runs_as_documented():
    text = (Path(__file__).parents[1] / "README.md").read_text()
    first, second = re.findall(r"```python\n(.*?)```", text, re.S)[:2]
    ns: dict = {}
    exec(compile(first, "README.md", "exec"), ns)
    exec(compile(second, "README.md", "exec"), ns)
    result = ns["result"]
    assert result.mode == "global" and result.nodes.statistic.shape == (1000, 1)
    assert result.estimate.shape == (1000, 5) and result.residual.shape == (1000, 7)
    assert np.all(result.detected[:100])
    # The total meter reads high: its row carries the largest normalized residual (tied
    # with the bypass meter's, which enters the same single redundancy at the mixer).
    res = np.abs(np.asarray(result.residual[:100]))
    total = result.row_names.index("total_meter (reads total)")
    np.testing.assert_allclose(res[:, total], res.max(axis=1), rtol=1e-6)
