"""How the Fig. 27 study (`scs_jax.studies.fig27`, Figs. 26–28) is summarised, printed,
tabulated and plotted."""

from __future__ import annotations

from ._common import value_range
from .accel import BIAS_UNIT, _diag_lines, _flat


def _fig27_summary(results: dict) -> dict:
    """Per method and trial set: FOM and correct-isolation ranges, and the first ratio
    reaching the thesis's acceptable 0.95."""

    def first(series, key, level=0.95):
        hit = [p["ratio"] for p in series if p[key][0] >= level]
        return min(hit) if hit else None

    out = {}
    for name, res in results.items():
        for trials in ("fresh", "tuning"):
            series = res[trials]
            out[f"{name}_{trials}"] = {
                "fom_acceptable_from_ratio": first(series, "fom"),
                "fom": value_range(series, "fom"),
                "correct_isolation_detected": value_range(series, "correct_isolation_detected"),
                "correct_isolation_all": value_range(series, "correct_isolation_all"),
                "isolation_acceptable_from_ratio": first(series, "correct_isolation_detected"),
            }
    return out


def _fig27_points(res: dict) -> list[dict]:
    rows = []
    for method in ("scs", "ft"):
        for trials in ("fresh", "tuning"):
            rows += [{"method": method, "trials_set": trials, **p} for p in res[method][trials]]
    return rows


def _fig27_text(r: dict) -> str:
    s = r["setting"]
    thr = ", ".join(f"{k} {v:.5f}" for k, v in r["ft_thresholds"].items())
    tf = ", ".join(f"{k} {v['fom']:.3f}" for k, v in r["ft"]["thresholds"].items())
    lines = [
        f"Fig. 27–28 (thesis §4.4.4): redundant accelerometers, accel_x (MIMU) bias = ratio × "
        f"{BIAS_UNIT}, {s['trials'][0]} + {s['trials'][1]} trials per point; SCS node P(FA) "
        f"{s['scs_pfa']:g}; FT tuned at ratio {s['tune_ratio']:g} on nodes {s['ft_nodes']} "
        f"(others high), gps_to_accel={s['gps_to_accel']}, command σ model "
        f"{s['sigma_cmd_model']:g} / simulated {s['sigma_cmd_sim']:g}",
        f"  FT thresholds (m/s²): {thr}; tuning FOM {tf}",
        "  two trial sets: fresh (scored) and tuning (FT tuned on them, the thesis's practice)",
        "  ratio | set    | SCS: P(FA)  P(MD)   FOM  corr/det corr/all | FT: P(FA)  P(MD)   FOM"
        "  corr/det corr/all",
    ]

    def cells(p: dict) -> str:
        return (
            f"{p['pfa'][0]:.3f}  {p['pmd'][0]:.3f}  {p['fom'][0]:.3f}   "
            f"{p['correct_isolation_detected'][0]:6.1%}   {p['correct_isolation_all'][0]:6.1%}"
        )

    for trials in ("fresh", "tuning"):
        for a, b in zip(r["scs"][trials], r["ft"][trials], strict=True):
            lines.append(f"  {a['ratio']:5g} | {trials:6} |      {cells(a)} |     {cells(b)}")
    t = r["thesis"]
    for key, label in (
        ("scs_fresh", "SCS fresh"),
        ("ft_fresh", "FT fresh"),
        ("ft_tuning", "FT tuning trials"),
    ):
        m = r["summary"][key]
        th = t[key.split("_")[0]]
        ci = m["correct_isolation_detected"]
        lines.append(
            f"  {label}: FOM ≥ 0.95 from ratio {m['fom_acceptable_from_ratio']} (thesis "
            f"{th['fom_acceptable_from_ratio']}); correct isolation {ci[0]:.1%}–{ci[1]:.1%} of "
            f"detected (thesis ≈ {th['correct_isolation']:.0%})"
        )
    for name in ("scs", "ft"):
        lines += _diag_lines(
            f"{name.upper()} at ratio {r['diagnostics']['ratio']:g} (fresh)", r["diagnostics"][name]
        )
    for name, v in r["variants"].items():
        extra = ""
        if "node_pfa" in v:
            extra = (
                f" (node P(FA) {v['node_pfa']:.5f} for system P(FA) {v['target_system_pfa']:.4f})"
            )
        if "ft" in v:
            extra += " FT thresholds " + ", ".join(
                f"{k} {x['threshold']:.5f}" for k, x in v["ft"]["thresholds"].items()
            )
        lines.append(f"  variant {name}{extra}:")
        for key, m in v["summary"].items():
            ci = m["correct_isolation_detected"]
            lines.append(
                f"    {key}: FOM {m['fom'][0]:.3f}–{m['fom'][1]:.3f}, ≥ 0.95 from ratio "
                f"{m['fom_acceptable_from_ratio']}; correct isolation {ci[0]:.1%}–{ci[1]:.1%}"
                " of detected"
            )
    lines.append(f"  ({r['runtime_s']:.1f} s)")
    return "\n".join(lines)


def _fig27_csv(report: dict) -> list[dict]:
    return [_flat(p, ("method", "trials_set", "ratio", "bias")) for p in report["points"]]


def _plot_fig27(report: dict):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 4.2), layout="constrained")
    panels = fig.subplots(1, 2)
    for ax, key, title in zip(
        panels,
        ("fom", "correct_isolation_detected"),
        ("detection FOM (Fig. 27)", "correct isolation (Fig. 28)"),
        strict=True,
    ):
        for method, mark in (("scs", "s"), ("ft", "o")):
            for trials, ls in (("fresh", "-"), ("tuning", "--")):
                pts = report[method][trials]
                ax.plot(
                    [p["ratio"] for p in pts],
                    [p[key][0] for p in pts],
                    mark + ls,
                    label=f"{method.upper()} ({trials} trials)",
                )
        matched = report["variants"].get("scs_system_pfa_matched")
        if matched is not None:
            pts = matched["scs"]["fresh"]
            ax.plot(
                [p["ratio"] for p in pts],
                [p[key][0] for p in pts],
                "s:",
                color="grey",
                label=f"SCS at node P(FA) {matched['node_pfa']:.5f}: the thesis's system P(FA)",
            )
        ax.axhline(0.95, color="grey", lw=0.8, ls=":")
        ax.set(xlabel="fault bias / MIMU σ", title=title)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    return fig
