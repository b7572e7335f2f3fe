"""Thesis §4.4.3, Figs. 24–25: the Fig. 22 fault (MIMU) at F/σ_env = 100 and 10.

    python benchmarks/fig24.py [--quick] [--trials N] [--seed S] [--out DIR]

Writes fig24.json, .csv and (with matplotlib) .png to DIR (default results/) and prints
ours beside the thesis's. The study is `scs_jax.studies.roc.fig24`.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from scs_jax.cli import main as cli


def main(argv: Sequence[str] | None = None) -> int:
    """`scs-jax reproduce fig24` with these arguments (--quick --trials --seed --out)."""
    return cli(["reproduce", "fig24", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    sys.exit(main())
