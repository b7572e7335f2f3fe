"""Thesis §4.4.4, Figs. 26–28: redundant accelerometers, SCS against FT tuned at bias/noise 8.

    python benchmarks/fig27.py [--quick] [--trials N] [--seed S] [--out DIR]

Writes fig27.json, .csv and (with matplotlib) .png to DIR (default results/) and prints
ours beside the thesis's. The study is `scs_jax.studies.fig27.fig27`.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from scs_jax.cli import main as cli


def main(argv: Sequence[str] | None = None) -> int:
    """`scs-jax reproduce fig27` with these arguments (--quick --trials --seed --out)."""
    return cli(["reproduce", "fig27", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    sys.exit(main())
