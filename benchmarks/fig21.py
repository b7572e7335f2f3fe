"""Thesis §4.4.2, Fig. 21: thruster 5 stuck off, temperature-sensor SNR 0–10.

    python benchmarks/fig21.py [--quick] [--trials N] [--seed S] [--out DIR]

1000 trials per point (quick 200); SNR 0 is the model without temperature sensors
(Fig. 17), also reported as its own line. Writes fig21.json, .csv and .png to DIR
(default results/) and prints ours beside the thesis's. The study itself is
`scs_jax.studies.fig21.fig21`.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from scs_jax.cli import main as cli


def main(argv: Sequence[str] | None = None) -> int:
    """`scs-jax reproduce fig21` with these arguments (--quick --trials --seed --out)."""
    return cli(["reproduce", "fig21", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    sys.exit(main())
