"""Figs. 11–13 (the single-node study of thesis §3.3.2, `scs_jax.studies.single_node`):
the report of one axis reading, its table, plot and files, and the `scs-jax reproduce
fig11` / `fig13` forms."""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax

from .report import write_json, write_report
from .single_node import (
    AXES,
    DEFAULT_RATIOS,
    DEFAULT_TRIALS,
    QUICK_RATIOS,
    QUICK_TRIALS,
    SENSITIVITY_BIASES,
    THESIS_FOM_AT_RATIO_1,
    THESIS_RETENTION,
    _check_axis,
    bias_sensitivity,
    calibrate_bias,
    run_study,
)

__all__ = [
    "axis_report",
    "demo",
    "fig11",
    "fig13",
    "format_table",
    "plot_report",
    "reproduce",
    "write_outputs",
]


def axis_report(
    axis: str,
    *,
    ratios: Sequence[float] = DEFAULT_RATIOS,
    bias: float | None = None,
    trials: int = DEFAULT_TRIALS,
    seed: int = 0,
    sensitivity_biases: Sequence[float] = SENSITIVITY_BIASES,
    sigma0: float = 1.0,
) -> dict[str, Any]:
    """The full report for one axis reading: the JSON written by the benchmark.

    Top level: bias, axis, retention {scs, ft}, thesis {scs, ft}, points (three values),
    and bias_sigma0, bias_reason, trials, seed, sigma0, retention_more (ft_fresh,
    scs_fresh, scs_expected), two_value {points, retention}, sensitivity, runtime_s.
    """
    start = time.perf_counter()
    if bias is None:
        bias = calibrate_bias(sigma0=sigma0)
        reason = (
            f"default: the bias at which SCS's expected FOM (Eq. 3.3, optimal P(FA)) at "
            f"ratio 1 equals {THESIS_FOM_AT_RATIO_1}, the starting value of the SCS curves "
            f"in Fig. 12; the thesis does not state its bias"
        )
    else:
        reason = "set by the caller"
    three = run_study(ratios, bias, trials, seed, axis, 3, sigma0)
    two = run_study(ratios, bias, trials, seed, axis, 2, sigma0)
    sens = bias_sensitivity(sensitivity_biases, axis=axis, trials=trials, seed=seed, sigma0=sigma0)
    ret = three["retention"]
    return {
        "bias": float(bias),
        "axis": axis,
        "retention": {"scs": ret["scs"], "ft": ret["ft"]},
        "thesis": dict(THESIS_RETENTION),
        "points": three["points"],
        "bias_sigma0": float(bias) / sigma0,
        "bias_reason": reason,
        "trials": trials,
        "seed": seed,
        "sigma0": sigma0,
        "retention_more": {k: v for k, v in ret.items() if k not in ("scs", "ft")},
        "two_value": {"points": two["points"], "retention": two["retention"]},
        "sensitivity": sens,
        "runtime_s": time.perf_counter() - start,
    }


_AXIS_LABEL = {"sd-ratio": "σ3 = ratio·σ0", "variance-ratio": "σ3² = ratio·σ0²"}


def format_table(report: dict[str, Any]) -> str:
    """The printed table of one `axis_report`."""
    axis, b = report["axis"], report["bias_sigma0"]
    lines = [
        f"Single node, thesis §3.3.2 — axis {axis} ({_AXIS_LABEL[axis]}), "
        f"bias on x2 = {b:.3f} σ0, {report['trials']} nominal + {report['trials']} faulty "
        f"trials per point, seed {report['seed']}",
        f"  bias: {report['bias_reason']}",
        "  three values (Figs. 11–12); FT-fresh = FT's tuned threshold scored on fresh trials",
        "  ratio  σ3/σ0 | SCS P(FA)  P(MD)    FOM  expected | FT     T  P(FA)  P(MD)    FOM  fresh",
    ]
    for p in report["points"]:
        s, f = p["scs"], p["ft"]
        lines.append(
            f"  {p['ratio']:5g} {p['sigmas'][-1] / report['sigma0']:6.3f} |"
            f"    {s['pfa']:.3f}  {s['pmd']:.3f}  {s['fom']:.3f}    {s['fom_expected']:.3f} |"
            f" {f['threshold']:6.3f}  {f['pfa']:.3f}  {f['pmd']:.3f}  {f['fom']:.3f}"
            f"  {f['fresh']['fom']:.3f}"
        )
    r, m, t = report["retention"], report["retention_more"], report["thesis"]
    lines += [
        f"  retention FOM(10)/FOM(1): SCS {r['scs']:.1%} ± {m['scs_se']:.1%} (thesis "
        f"{t['scs']:.0%}; expected {m['scs_expected']:.1%}), FT {r['ft']:.1%} ± "
        f"{m['ft_se']:.1%} (thesis {t['ft']:.0%}; fresh {m['ft_fresh']:.1%})",
        "  two values (Fig. 13, dof 1), σ2/σ0 varied:",
        "  ratio  σ2/σ0 |   SCS  expected |    FT  FT-fresh  FT−SCS",
    ]
    for p in report["two_value"]["points"]:
        s, f = p["scs"], p["ft"]
        lines.append(
            f"  {p['ratio']:5g} {p['sigmas'][-1] / report['sigma0']:6.3f} |"
            f" {s['fom']:.3f}     {s['fom_expected']:.3f} | {f['fom']:.3f}     "
            f"{f['fresh']['fom']:.3f}  {f['fom'] - s['fom']:+.3f}"
        )
    lines += [
        "  bias sensitivity (three values, ratios 1 and 10):",
        "   b/σ0 | SCS FOM(1)  expected | retention: SCS  expected      FT  FT-fresh",
    ]
    for row in report["sensitivity"]:
        lines.append(
            f"  {row['bias_sigma0']:5g} |      {row['scs_fom_1']:.3f}"
            f"     {row['scs_fom_expected_1']:.3f} |"
            f"           {row['retention_scs']:5.1%}     {row['retention_scs_expected']:5.1%}"
            f"   {row['retention_ft']:5.1%}     {row['retention_ft_fresh']:5.1%}"
        )
    return "\n".join(lines)


def plot_report(report: dict[str, Any]):
    """FOM against ratio (matplotlib Figure, no pyplot): three values (Fig. 11), two (Fig. 13)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 4.2), layout="constrained")
    label = "σ3²/σ0²" if report["axis"] == "variance-ratio" else "σ3/σ0"
    panels = [
        (report["points"], f"three values, bias on x2 (Figs. 11–12); x-axis {label}", label),
        (report["two_value"]["points"], "two values (Fig. 13)", label.replace("3", "2")),
    ]
    for ax, (points, title, xlabel) in zip(fig.subplots(1, 2), panels, strict=True):
        r = [p["ratio"] for p in points]
        ax.plot(r, [p["ft"]["fom"] for p in points], "o-", label="FT (tuned on scored trials)")
        ax.plot(r, [p["ft"]["fresh"]["fom"] for p in points], "o--", alpha=0.6, label="FT (fresh)")
        ax.plot(r, [p["scs"]["fom"] for p in points], "s-", label="SCS")
        ax.plot(r, [p["scs"]["fom_expected"] for p in points], "k:", label="SCS expected")
        ax.set(title=title, xlabel=xlabel, ylabel="FOM (Eq. 3.6)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(
        f"axis {report['axis']}, bias {report['bias_sigma0']:.3f} σ0, {report['trials']} nominal"
        f" + {report['trials']} faulty trials per point"
    )
    return fig


def _csv_rows(report: dict[str, Any]) -> list[dict[str, Any]]:
    rows = []
    for n, points in ((3, report["points"]), (2, report["two_value"]["points"])):
        for p in points:
            s, f = p["scs"], p["ft"]
            rows.append(
                {
                    "axis": report["axis"],
                    "n_values": n,
                    "ratio": p["ratio"],
                    "sigma_varied": p["sigmas"][-1],
                    "bias": report["bias"],
                    "scs_lam": s["lam"],
                    "scs_pfa_input": s["pfa_input"],
                    "scs_threshold": s["threshold"],
                    "scs_pfa": s["pfa"],
                    "scs_pmd": s["pmd"],
                    "scs_fom": s["fom"],
                    "scs_pmd_expected": s["pmd_expected"],
                    "scs_fom_expected": s["fom_expected"],
                    "scs_fom_fresh": s["fresh"]["fom"],
                    "ft_threshold": f["threshold"],
                    "ft_pfa": f["pfa"],
                    "ft_pmd": f["pmd"],
                    "ft_fom": f["fom"],
                    "ft_pfa_fresh": f["fresh"]["pfa"],
                    "ft_pmd_fresh": f["fresh"]["pmd"],
                    "ft_fom_fresh": f["fresh"]["fom"],
                }
            )
    return rows


def write_outputs(report: dict[str, Any], out_dir: str | Path) -> list[Path]:
    """Write single_node_<axis>.json, .csv and (with matplotlib) .png; returns the paths."""
    stem = f"single_node_{report['axis']}"
    return write_report(report, stem, out_dir, rows=_csv_rows, plot=plot_report)


def reproduce(
    out_dir: str | Path | None = None,
    *,
    axes: Sequence[str] = AXES,
    quick: bool = False,
    trials: int | None = None,
    seed: int = 0,
    bias: float | None = None,
    ratios: Sequence[float] | None = None,
) -> tuple[dict[str, dict[str, Any]], str]:
    """Run the study for each axis reading; write outputs when `out_dir` is given.

    quick: 200 trials and ratios (1, 2, 5, 10, 15) unless given. Runs in float64
    whatever the global `jax_enable_x64`. Returns ({axis: report}, printed text).
    """
    for axis in axes:
        _check_axis(axis)
    trials = trials or (QUICK_TRIALS if quick else DEFAULT_TRIALS)
    ratios = ratios or (QUICK_RATIOS if quick else DEFAULT_RATIOS)
    reports, texts = {}, []
    for axis in axes:
        with jax.enable_x64(True):  # the same numbers whatever the caller's setting
            rep = axis_report(axis, ratios=ratios, bias=bias, trials=trials, seed=seed)
        reports[axis] = rep
        texts.append(format_table(rep))
        if out_dir is not None:
            written = write_outputs(rep, out_dir)
            texts.append("  wrote " + ", ".join(str(p) for p in written))
        texts.append(f"  ({rep['runtime_s']:.1f} s)")
    return reports, "\n".join(texts)


def demo(quick: bool = True) -> str:
    """Run the study (both axis readings; small when `quick`) and return the printed table."""
    return reproduce(None, quick=quick)[1]


def fig11(out_dir=None, *, trials=None, seed=0, quick=False):
    """Figs. 11–12: three values, both readings of the axis; headline = the variance-ratio
    reading's retention beside the thesis's (see RESULTS.md for why that reading)."""
    reports, text = reproduce(out_dir, quick=quick, trials=trials, seed=seed)
    result = {
        "bias": reports["sd-ratio"]["bias"],
        "retention": {axis: rep["retention"] for axis, rep in reports.items()},
        "thesis": THESIS_RETENTION,
        "points": {axis: rep["points"] for axis, rep in reports.items()},
    }
    if out_dir is not None:
        write_json(result, Path(out_dir) / "fig11.json")
    return result, text


def fig13(out_dir=None, *, trials=None, seed=0, quick=False):
    """Fig. 13: two values; SCS and FT should be indistinguishable."""
    reports, text = reproduce(None, quick=quick, trials=trials, seed=seed)
    result = {
        "bias": reports["sd-ratio"]["bias"],
        "retention": {axis: rep["two_value"]["retention"] for axis, rep in reports.items()},
        "thesis": {"claim": "FT and SCS indistinguishable"},
        "points": {axis: rep["two_value"]["points"] for axis, rep in reports.items()},
    }
    if out_dir is not None:
        write_json(result, Path(out_dir) / "fig13.json")
    return result, text
