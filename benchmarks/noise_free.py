"""Thesis §4.4 (first validation step): every single fault at tiny noise, suspect sets.

    python benchmarks/noise_free.py [--quick] [--trials N] [--seed S] [--out DIR]

4 trials per fault (quick 1), Fig. 16 and Fig. 17 models. Writes noise_free.json,
.csv, .png and the markdown table noise_free.md to DIR (default results/) and prints the
suspect sets. The study itself is `scs_jax.studies.noise_free.noise_free`.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from scs_jax.cli import main as cli


def main(argv: Sequence[str] | None = None) -> int:
    """`scs-jax reproduce noise_free` with these arguments (--quick --trials --seed --out)."""
    return cli(["reproduce", "noise_free", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    sys.exit(main())
