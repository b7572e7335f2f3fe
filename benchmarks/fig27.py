"""Thesis §4.4.4, Figs. 26–28: redundant accelerometers, SCS against FT tuned at bias/noise 8.

    python benchmarks/fig27.py [--quick] [--trials N] [--seed S] [--out DIR]

Writes fig27.json, .csv and (with matplotlib) .png to DIR (default results/) and prints
ours beside the thesis's. The study is `scs_jax.apps.spacecraft.study_isolation.fig27`.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from scs_jax.apps.spacecraft.study_isolation import fig27


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="100 + 100 trials, fewer points")
    parser.add_argument("--trials", type=int, help="nominal and faulty trials per point (1000)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="results", help="output folder")
    args = parser.parse_args(argv)
    if args.trials is not None and args.trials < 1:
        parser.error(f"--trials must be >= 1; got {args.trials}")
    _, text = fig27(args.out, trials=args.trials, seed=args.seed, quick=args.quick)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
