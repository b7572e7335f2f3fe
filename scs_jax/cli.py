"""`scs-jax` command line: demo, reproduce a thesis figure.

scs-jax demo [--trials N] [--pfa P] [--out DIR]
scs-jax reproduce STUDY [--trials N] [--seed S] [--out DIR] [--quick]
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from pathlib import Path

# STUDY -> (module, function); each returns (json dict, printed text) and writes DIR/STUDY.json.
STUDIES = {
    "fig11": ("scs_jax.reproduce", "fig11"),
    "fig13": ("scs_jax.reproduce", "fig13"),
    "fig20": ("scs_jax.apps.spacecraft.study_detection", "fig20"),
    "fig21": ("scs_jax.apps.spacecraft.study_detection", "fig21"),
    "fig22": ("scs_jax.apps.spacecraft.study_isolation", "fig22"),
    "fig24": ("scs_jax.apps.spacecraft.study_isolation", "fig24"),
    "fig27": ("scs_jax.apps.spacecraft.study_isolation", "fig27"),
    "noise_free": ("scs_jax.apps.spacecraft.study_detection", "noise_free"),
}


def _study(name: str):
    module, fn = STUDIES[name]
    return getattr(importlib.import_module(module), fn)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="scs-jax", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = parser.add_subparsers(dest="command", required=True)
    d = sub.add_parser("demo", help="the spacecraft demo (make demo)")
    d.add_argument("--trials", type=int, default=2000)
    d.add_argument("--pfa", type=float, default=0.003)
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--out", default="results")
    r = sub.add_parser("reproduce", help="reproduce a thesis figure")
    r.add_argument("study", choices=[*STUDIES, "all"])
    r.add_argument("--trials", type=int, default=None, help="trials per point")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--out", default="results")
    r.add_argument("--quick", action="store_true", help="small trial counts (CI)")
    args = parser.parse_args(argv)
    if getattr(args, "trials", None) is not None and args.trials < 1:
        parser.error(f"--trials must be >= 1; got {args.trials}")

    from .jaxconfig import configure

    configure()
    if args.command == "demo":
        from .demo import demo

        demo(trials=args.trials, pfa=args.pfa, seed=args.seed, out=args.out)
        return 0
    names = list(STUDIES) if args.study == "all" else [args.study]
    out = Path(args.out)
    for name in names:
        result, text = _study(name)(out, trials=args.trials, seed=args.seed, quick=args.quick)
        print(text)
        path = out / f"{name}.json"
        if not path.exists():
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(result, indent=1, default=float))
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
