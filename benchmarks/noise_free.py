"""Thesis §4.4 (first validation step): every single fault at tiny noise, suspect sets.

    python benchmarks/noise_free.py [--quick] [--trials N] [--seed S] [--out DIR]

4 trials per fault (quick 1), Fig. 16 and Fig. 17 models. Writes noise_free.json,
.csv, .png and the markdown table noise_free.md to DIR (default results/) and prints the
suspect sets. The study itself is `scs_jax.apps.spacecraft.study_detection.noise_free`.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence

from scs_jax.apps.spacecraft.study_detection import noise_free


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="a small, fast run")
    parser.add_argument("--trials", type=int, help="trials per point (default: the thesis's)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="results", help="output folder")
    args = parser.parse_args(argv)
    if args.trials is not None and args.trials < 1:
        parser.error(f"--trials must be >= 1; got {args.trials}")
    start = time.perf_counter()
    _, text = noise_free(args.out, trials=args.trials, seed=args.seed, quick=args.quick)
    print(text)
    print(f"total {time.perf_counter() - start:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
