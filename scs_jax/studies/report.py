"""The one report writer of the studies and benchmarks: JSON, CSV, PNG and Markdown.

    paths = write_report(report, "fig20", "results", rows=rows, plot=plot_fn)

`json_default` is the one conversion of NumPy and JAX values to JSON (arrays to lists,
scalars to numbers); `dumps` writes a report with it.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np

__all__ = ["dumps", "json_default", "write_csv", "write_json", "write_report"]


def json_default(x: Any) -> Any:
    """`json.dumps`'s `default=`: NumPy / JAX arrays and scalars as lists and numbers."""
    if isinstance(x, np.generic | np.ndarray | jax.Array):
        return np.asarray(x).tolist()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def dumps(obj: Any, indent: int | None = 2) -> str:
    """`obj` as JSON text (`json_default` for arrays), ending in a newline when indented."""
    text = json.dumps(obj, indent=indent, default=json_default)
    return text + "\n" if indent is not None else text


def write_json(obj: Any, path: str | Path, indent: int | None = 2) -> Path:
    """Write `obj` as JSON to `path` (its folder made if need be); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(dumps(obj, indent))
    return path


def write_csv(rows: Sequence[dict], path: str | Path) -> Path:
    """Write dict rows as CSV; the columns are every key, in order of first appearance."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(dict.fromkeys(k for r in rows for k in r)))
        writer.writeheader()
        writer.writerows(rows)
    return path


def write_report(
    report: dict,
    stem: str,
    out_dir: str | Path,
    *,
    rows: Sequence[dict] | Callable[[dict], Sequence[dict]] | None = None,
    plot: Callable[[dict], Any] | None = None,
    markdown: str | None = None,
) -> list[Path]:
    """out_dir/stem.json, and .csv (`rows`, or `rows(report)`), .png (`plot(report)`, a
    matplotlib Figure; skipped without matplotlib) and .md (`markdown`) when given.
    Returns the paths written."""
    out = Path(out_dir)
    paths = [write_json(report, out / f"{stem}.json")]
    if rows is not None:
        paths.append(write_csv(rows(report) if callable(rows) else rows, out / f"{stem}.csv"))
    if plot is not None:
        try:
            fig = plot(report)
        except ImportError:  # no matplotlib
            pass
        else:
            fig.savefig(out / f"{stem}.png", dpi=120)
            paths.append(out / f"{stem}.png")
    if markdown is not None:
        (out / f"{stem}.md").write_text(markdown + "\n")
        paths.append(out / f"{stem}.md")
    return paths


def wrote(paths: Sequence[Path]) -> str:
    """The "wrote …" line the studies add to their printed text."""
    return "\n  wrote " + ", ".join(str(p) for p in paths)
