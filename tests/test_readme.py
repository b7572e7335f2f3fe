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
