"""Thesis §4.4.2, Fig. 21: thruster 5 stuck off, temperature-sensor SNR 0–10.

    python benchmarks/fig21.py [--quick] [--trials N] [--seed S] [--out DIR]

1000 trials per point (quick 200); SNR 0 is the model without temperature sensors
(Fig. 17), also reported as its own line. Writes fig21.json, .csv and .png to DIR
(default results/) and prints ours beside the thesis's. The study itself is
`scs_jax.apps.spacecraft.study_detection.fig21`.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence

from scs_jax.apps.spacecraft.study_detection import fig21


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
    _, text = fig21(args.out, trials=args.trials, seed=args.seed, quick=args.quick)
    print(text)
    print(f"total {time.perf_counter() - start:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
