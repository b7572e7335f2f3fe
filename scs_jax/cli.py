"""`scs-jax` command line: demo, reproduce a thesis figure.

scs-jax demo [--trials N] [--pfa P] [--out DIR]
scs-jax reproduce STUDY [--trials N] [--seed S] [--out DIR] [--quick]
                        [--mode MODE] [--sigma-cmd-model S] [--sigma-cmd-sim S]
"""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path

# STUDY -> (module, function, what it is); each function returns (json dict, printed
# text) and writes DIR/STUDY.json. The descriptions are `scs-jax reproduce --help`'s.
STUDIES = {
    "fig11": (
        "scs_jax.studies.fig11",
        "fig11",
        "Figs. 11-12, §3.3.2: one node, 3 values, SCS vs FT as one degrades",
    ),
    "fig13": (
        "scs_jax.studies.fig11",
        "fig13",
        "Fig. 13, §3.3.2: one node, 2 values, where SCS and FT coincide",
    ),
    "fig20": (
        "scs_jax.studies.fig20",
        "fig20",
        "Fig. 20, §4.4.1: spacecraft system P(FA) vs node P(FA)",
    ),
    "fig21": (
        "scs_jax.studies.fig21",
        "fig21",
        "Fig. 21, §4.4.2: thruster 5 off, suspects vs temperature SNR",
    ),
    "fig22": (
        "scs_jax.studies.roc",
        "fig22",
        "Figs. 22-23: accelerometer bias ROC, MIMU vs LN200",
    ),
    "fig24": (
        "scs_jax.studies.roc",
        "fig24",
        "Figs. 24-25: the Fig. 22 fault at thrust/env. noise 100 and 10",
    ),
    "fig27": (
        "scs_jax.studies.fig27",
        "fig27",
        "Figs. 26-28, §4.4.4: redundant accelerometers, SCS vs tuned FT",
    ),
    "noise_free": (
        "scs_jax.studies.noise_free",
        "noise_free",
        "§4.4: every single fault at tiny noise, its suspect set",
    ),
    "sigma-cmd": (
        "scs_jax.studies.sigma_cmd",
        "sigma_cmd_sweep",
        "SPEC §10.3: Figs. 20, 22 vs the command σ the model assumes",
    ),
}


MODE_STUDIES = ("fig21", "fig22", "noise_free")
CMD_STUDIES = ("fig20", "fig22", "fig27")  # take --sigma-cmd-model / --sigma-cmd-sim


def study(name: str):
    """The study function behind `scs-jax reproduce NAME` (a key of `STUDIES`):
    fn(out, trials=, seed=, quick=, ...) -> (result dict, text)."""
    module, fn, _ = STUDIES[name]
    return getattr(importlib.import_module(module), fn)


def _studies_help() -> str:
    width = max(map(len, STUDIES))
    lines = [f"  {name:<{width}}  {what}" for name, (_, _, what) in STUDIES.items()]
    return "\n".join(["studies:", *lines, f"  {'all':<{width}}  every study above, in order"])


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
    r = sub.add_parser(
        "reproduce",
        help="reproduce a thesis figure",
        description="Reproduce a thesis study; writes DIR/STUDY.json beside the thesis's "
        "numbers (RESULTS.md).",
        epilog=_studies_help(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    r.add_argument("study", choices=[*STUDIES, "all"], metavar="STUDY", help="see below")
    r.add_argument("--trials", type=int, default=None, help="trials per point")
    r.add_argument("--seed", type=int, default=0, help="PRNG seed (default 0)")
    r.add_argument("--out", default="results", help="output directory (default results)")
    r.add_argument("--quick", action="store_true", help="small trial counts (CI)")
    r.add_argument(
        "--mode",
        choices=["one_pass", "global"],
        default="one_pass",
        help="consistency mode for the studies that take one (fig21, fig22, noise_free); "
        "default one_pass, the thesis's method",
    )
    for flag, what in (("model", "the model assumes"), ("sim", "the simulator draws")):
        r.add_argument(
            f"--sigma-cmd-{flag}",
            type=float,
            default=None,
            metavar="S",
            help=f"command read-back σ {what} (SPEC §10.3; {', '.join(CMD_STUDIES)}); "
            "default 0, exact commands",
        )
    args = parser.parse_args(argv)
    if getattr(args, "mode", "one_pass") != "one_pass" and args.study not in MODE_STUDIES:
        parser.error(f"--mode applies to {', '.join(MODE_STUDIES)}; not to {args.study}")
    sigmas = {
        f"sigma_cmd_{k}": v
        for k in ("model", "sim")
        if (v := getattr(args, f"sigma_cmd_{k}", None)) is not None
    }
    if sigmas and args.study not in CMD_STUDIES:
        parser.error(
            f"--sigma-cmd-model/--sigma-cmd-sim apply to {', '.join(CMD_STUDIES)}; "
            f"not to {args.study}"
        )
    for k, v in sigmas.items():
        if not v >= 0 or v == float("inf"):  # NaN fails too
            parser.error(f"--{k.replace('_', '-')} must be a finite number >= 0; got {v}")
    if getattr(args, "trials", None) is not None and args.trials < 1:
        parser.error(f"--trials must be >= 1; got {args.trials}")
    if args.command == "demo" and not 0 < args.pfa < 1:  # NaN fails too
        parser.error(f"--pfa must lie in (0, 1); got {args.pfa}")

    from .jaxconfig import configure

    configure()
    if args.command == "demo":
        from .apps.spacecraft.demo import demo

        demo(trials=args.trials, pfa=args.pfa, seed=args.seed, out=args.out)
        return 0
    from .studies.report import write_json

    names = list(STUDIES) if args.study == "all" else [args.study]
    out = Path(args.out)
    for name in names:
        extra = {"mode": args.mode} if args.mode != "one_pass" else {}
        extra.update(sigmas)
        if name == "sigma-cmd":  # minutes in full: show its progress
            extra["progress"] = True
        result, text = study(name)(
            out, trials=args.trials, seed=args.seed, quick=args.quick, **extra
        )
        print(text)
        path = out / f"{name.replace('-', '_')}.json"
        if not path.exists():
            write_json(result, path, indent=1)
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
