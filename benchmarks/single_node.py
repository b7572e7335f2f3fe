"""Thesis §3.3.2, Figs. 11–13: SCS against FT at one node, both readings of the σ-ratio axis.

    python benchmarks/single_node.py [--quick] [--trials N] [--seed S] [--bias B]
        [--axis sd-ratio|variance-ratio|both] [--out DIR]

Writes single_node_<axis>.json, .csv and .png per axis reading to DIR (default
results/single_node) and prints the tables with the retentions beside the thesis's
97 % (SCS) and 87 % (FT). The study itself is `scs_jax.studies.single_node` (its
report `scs_jax.studies.fig11`).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence

from scs_jax.studies.fig11 import reproduce
from scs_jax.studies.single_node import AXES


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="200 trials, ratios 1 2 5 10 15")
    parser.add_argument("--trials", type=int, help="nominal and faulty trials per point (1000)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--bias",
        type=float,
        help="bias on x2 in units of σ0 (σ0 = 1); default: SCS's expected FOM at ratio 1 = 0.99",
    )
    parser.add_argument("--axis", choices=[*AXES, "both"], default="both")
    parser.add_argument("--out", default="results/single_node", help="output folder")
    args = parser.parse_args(argv)
    if args.trials is not None and args.trials < 1:
        parser.error(f"--trials must be >= 1; got {args.trials}")
    start = time.perf_counter()
    _, text = reproduce(
        args.out,
        axes=AXES if args.axis == "both" else (args.axis,),
        quick=args.quick,
        trials=args.trials,
        seed=args.seed,
        bias=args.bias,
    )
    print(text)
    print(f"total {time.perf_counter() - start:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
