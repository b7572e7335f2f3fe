"""Thesis §4.4.3, Figs. 22–23: accel_x bias 9 × 0.00212 m/s², MIMU vs LN200 accelerometers.

    python benchmarks/fig22.py [--quick] [--trials N] [--seed S] [--out DIR]

Writes fig22.json, .csv and (with matplotlib) .png to DIR (default results/) and prints
ours beside the thesis's. The study is `scs_jax.studies.roc.fig22`.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from scs_jax.cli import main as cli


def main(argv: Sequence[str] | None = None) -> int:
    """`scs-jax reproduce fig22` with these arguments (--quick --trials --seed --out)."""
    return cli(["reproduce", "fig22", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    sys.exit(main())
