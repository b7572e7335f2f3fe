"""Thesis §4.4.1, Fig. 20: system-level P(FA) against node-level P(FA), nominal trials.

    python benchmarks/fig20.py [--quick] [--trials N] [--seed S] [--out DIR]

10,000 trials per point (quick 500), with the command read-back σ sensitivity
(cmd_sd 0, 0.01, 0.1, 0.5). Writes fig20.json, .csv and .png to DIR (default results/)
and prints ours beside the thesis's and the analytic prediction. The study itself is
`scs_jax.studies.fig20.fig20`.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from scs_jax.cli import main as cli


def main(argv: Sequence[str] | None = None) -> int:
    """`scs-jax reproduce fig20` with these arguments (--quick --trials --seed --out)."""
    return cli(["reproduce", "fig20", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    sys.exit(main())
