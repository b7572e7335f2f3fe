"""Figures 11 and 13 (the single-node study, §3.3.2) in the `scs-jax reproduce` form."""

from __future__ import annotations

import json
from pathlib import Path

from . import single_node

__all__ = ["fig11", "fig13"]


def _write(out_dir, name, result):
    if out_dir is not None:
        path = Path(out_dir) / f"{name}.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(result, indent=1, default=float))


def fig11(out_dir=None, *, trials=None, seed=0, quick=False):
    """Figs. 11–12: three values, both readings of the axis; headline = the variance-ratio
    reading's retention beside the thesis's (see RESULTS.md for why that reading)."""
    reports, text = single_node.reproduce(out_dir, quick=quick, trials=trials, seed=seed)
    result = {
        "bias": reports["sd-ratio"]["bias"],
        "retention": {axis: rep["retention"] for axis, rep in reports.items()},
        "thesis": single_node.THESIS_RETENTION,
        "points": {axis: rep["points"] for axis, rep in reports.items()},
    }
    _write(out_dir, "fig11", result)
    return result, text


def fig13(out_dir=None, *, trials=None, seed=0, quick=False):
    """Fig. 13: two values; SCS and FT should be indistinguishable."""
    reports, text = single_node.reproduce(None, quick=quick, trials=trials, seed=seed)
    result = {
        "bias": reports["sd-ratio"]["bias"],
        "retention": {axis: rep["two_value"]["retention"] for axis, rep in reports.items()},
        "thesis": {"claim": "FT and SCS indistinguishable"},
        "points": {axis: rep["two_value"]["points"] for axis, rep in reports.items()},
    }
    _write(out_dir, "fig13", result)
    return result, text
