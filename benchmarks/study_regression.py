"""Same-seed regression harness: every study in quick mode, its JSON numbers against a file.

    python benchmarks/study_regression.py [--write] [--only NAME ...] [--file PATH]

Runs each `scs-jax reproduce` study (`scs_jax.cli.STUDIES`, plus Fig. 20 and Fig. 22 at
a model command σ of 0.06) with `quick=True` and seed 0, keeps its JSON report less what
varies run to run (runtimes), and compares it with tests/data/study_quick_numbers.json:
counts, strings and flags exactly, floats to a relative 1e-12. `--write` writes the file
instead (do that only on code whose numbers are the reference). Exit status 1 on a
difference. tests/test_study_regression.py checks the cheap studies of the same file.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

NUMBERS = Path(__file__).resolve().parent.parent / "tests" / "data" / "study_quick_numbers.json"

# case -> (cli study, extra keyword arguments)
CASES: dict[str, tuple[str, dict[str, Any]]] = {
    "fig11": ("fig11", {}),
    "fig13": ("fig13", {}),
    "fig20": ("fig20", {}),
    "fig20_cmd0.06": ("fig20", {"sigma_cmd_model": 0.06}),
    "fig21": ("fig21", {}),
    "noise_free": ("noise_free", {}),
    "fig22": ("fig22", {}),
    "fig22_cmd0.06": ("fig22", {"sigma_cmd_model": 0.06}),
    "fig24": ("fig24", {}),
    "fig27": ("fig27", {}),
    "sigma-cmd": ("sigma-cmd", {}),
}

_VARYING = ("runtime", "seconds", "timestamp", "wall_s", "compile_s")
RTOL = 1e-12


def _default(x: Any) -> Any:
    tolist = getattr(x, "tolist", None)
    if tolist is not None:
        return tolist()
    return float(x)


def _strip(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _strip(v) for k, v in x.items() if not any(s in str(k) for s in _VARYING)}
    if isinstance(x, list | tuple):
        return [_strip(v) for v in x]
    return x


def run_case(name: str, seed: int = 0) -> dict[str, Any]:
    """The study of case `name` in quick mode at `seed`: its JSON numbers, runtimes dropped."""
    from scs_jax.cli import study

    which, extra = CASES[name]
    result, _ = study(which)(None, trials=None, seed=seed, quick=True, **extra)
    return _strip(json.loads(json.dumps(result, default=_default)))


def differences(want: Any, got: Any, path: str = "") -> Iterator[str]:
    """Where `got` differs from `want`: exact but for floats (relative 1e-12, NaN = NaN)."""
    if isinstance(want, dict) and isinstance(got, dict):
        for k in sorted(set(want) | set(got)):
            if k not in got or k not in want:
                yield f"{path}/{k}: only in {'want' if k in want else 'got'}"
            else:
                yield from differences(want[k], got[k], f"{path}/{k}")
    elif isinstance(want, list) and isinstance(got, list):
        if len(want) != len(got):
            yield f"{path}: length {len(got)} != {len(want)}"
        else:
            for i, (a, b) in enumerate(zip(want, got, strict=True)):
                yield from differences(a, b, f"{path}[{i}]")
    elif isinstance(want, float) or isinstance(got, float):
        ok = isinstance(want, int | float) and isinstance(got, int | float)
        ok = ok and not isinstance(want, bool) and not isinstance(got, bool)
        if ok and not (math.isnan(want) and math.isnan(got)):
            ok = want == got or math.isclose(want, got, rel_tol=RTOL, abs_tol=0.0)
        if not ok:
            yield f"{path}: {got!r} != {want!r}"
    elif type(want) is not type(got) or want != got:
        yield f"{path}: {got!r} != {want!r}"


def main(argv: Sequence[str] | None = None) -> int:
    """Run the cases; write the numbers file (--write) or compare against it."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", action="store_true", help="write the numbers file")
    ap.add_argument("--only", nargs="+", choices=list(CASES), help="these cases only")
    ap.add_argument("--file", type=Path, default=NUMBERS)
    args = ap.parse_args(argv)
    import jax

    from scs_jax.jaxconfig import configure

    # the test suite's settings (tests/conftest.py), so that its numbers are these
    jax.config.update("jax_enable_x64", True)
    jax.config.update("jax_numpy_dtype_promotion", "strict")
    configure()
    names = args.only or list(CASES)
    want = {} if args.write else json.loads(args.file.read_text())
    got: dict[str, Any] = {}
    bad = 0
    for name in names:
        t0 = time.perf_counter()
        got[name] = run_case(name)
        diffs = [] if args.write else list(differences(want.get(name), got[name], name))
        bad += bool(diffs)
        status = "written" if args.write else ("DIFFERS" if diffs else "same")
        print(f"{name:<15} {time.perf_counter() - t0:7.1f} s  {status}", flush=True)
        for d in diffs[:20]:
            print(f"    {d}")
    if args.write:
        if args.only and args.file.exists():
            got = {**json.loads(args.file.read_text()), **got}
        args.file.parent.mkdir(parents=True, exist_ok=True)
        args.file.write_text(json.dumps(got, indent=1, sort_keys=True) + "\n")
        print(f"wrote {args.file}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
