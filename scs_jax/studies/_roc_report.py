"""How the ROC study (`scs_jax.studies.roc`, Figs. 22–25) is summarised, printed,
tabulated and plotted."""

from __future__ import annotations

import math
from collections.abc import Sequence

from ._common import value_range
from .accel import _diag_lines, _flat

PLOTTED_PFA = 0.1  # Figs. 22 and 24 plot system P(FA) from 0 to 0.1


def _roc_summary(points: list[dict], claim: dict | None = None) -> dict:
    """Ranges over the points inside the thesis's plotted P(FA) range (≤ 0.1) and all."""
    shown = [p for p in points if p["pfa"][0] <= PLOTTED_PFA] or points
    best = max(points, key=lambda p: p["fom"][0])
    out = {
        "points_in_plotted_range": len(shown),
        "pfa": value_range(shown, "pfa"),
        "pmd": value_range(shown, "pmd"),
        "correct_isolation_detected": value_range(shown, "correct_isolation_detected"),
        "correct_isolation_all": value_range(shown, "correct_isolation_all"),
        "mean_suspects": value_range(shown, "mean_suspects"),
        "all_points": {
            k: value_range(points, k)
            for k in (
                "pfa",
                "pmd",
                "correct_isolation_detected",
                "correct_isolation_all",
                "mean_suspects",
            )
        },
        "best_fom": {
            "node_pfa": best["node_pfa"],
            "pfa": best["pfa"][0],
            "pmd": best["pmd"][0],
            "fom": best["fom"][0],
        },
        "lambda_ax": points[0]["expected"]["lambda"],
        "dof_ax": points[0]["expected"]["dof"],
    }
    if claim is not None:
        ok = [p for p in points if p["pfa"][0] < claim["claim_pfa"]]
        out["claim"] = {
            "text": claim["claim"],
            "min_pmd_at_pfa_below": min((p["pmd"][0] for p in ok), default=math.nan),
            "met": any(p["pmd"][0] < claim["claim_pmd"] for p in ok),
        }
    return out


def _roc_table(title: str, points: list[dict]) -> list[str]:
    lines = [
        f"  {title}",
        "    node P(FA) | P(FA)   P(MD)   FOM   | correct/det  correct/all | suspects"
        " | expected node P(MD)",
    ]
    for p in points:
        lines.append(
            f"    {p['node_pfa']:10.2e} | {p['pfa'][0]:.4f}  {p['pmd'][0]:.4f}  {p['fom'][0]:.3f}"
            f" |    {p['correct_isolation_detected'][0]:6.1%}       "
            f"{p['correct_isolation_all'][0]:6.1%} |   {p['mean_suspects']:5.2f}"
            f"  | {p['expected']['node_pmd']:.4f}"
        )
    return lines


def _summary_line(name: str, s: dict, thesis: dict) -> str:
    ci = s["correct_isolation_detected"]
    ca = s["correct_isolation_all"]
    line = (
        f"  {name}: λ_ax {s['lambda_ax']:.1f} (dof {s['dof_ax']}); correct isolation, "
        f"P(FA) ≤ {PLOTTED_PFA}: {ci[0]:.1%}–{ci[1]:.1%} of detected, {ca[0]:.1%}–"
        f"{ca[1]:.1%} of all faulty"
    )
    if "correct_isolation" in thesis:
        t = thesis["correct_isolation"]
        line += f" (thesis {t[0]:.1%}–{t[1]:.1%})"
    ms = s["mean_suspects"]
    line += f"; mean suspects {ms[0]:.2f}–{ms[1]:.2f} (thesis ≈ 8)"
    if "claim" in s:
        c = s["claim"]
        line += (
            f"; {c['text']}: {'met' if c['met'] else 'NOT met'} (min P(MD) at those "
            f"P(FA): {c['min_pmd_at_pfa_below']:.4f})"
        )
    return line


def _roc_text(r: dict, head: str, shown: Sequence[tuple]) -> str:
    """The printed ROC study: `shown` = (key, point field, its value, label, table title)
    per curve."""
    lines = [head]
    for _, field, value, _, title in shown:
        lines += _roc_table(title, [p for p in r["points"] if p[field] == value])
    for key, _, _, label, _ in shown:
        lines.append(_summary_line(label, r[key], r["thesis"][key]))
    for key, _, _, label, _ in shown:
        if key in r["diagnostics"]:
            d = r["diagnostics"][key]
            lines += _diag_lines(f"{label} at node P(FA) {d['node_pfa']}", d)
    for name, v in r["variants"].items():
        lines.append(f"  variant {name}:")
        for key, _, _, label, _ in shown:
            lines.append("  " + _summary_line(label, v[key], r["thesis"][key]))
    lines.append(f"  ({r['runtime_s']:.1f} s)")
    return "\n".join(lines)


def _roc_csv(report: dict) -> list[dict]:
    lead = ("imu", "accel_sd", "f_over_env", "env_force_sd", "model_env_force_sd", "node_pfa")
    return [_flat(p, lead) for p in report["points"]]


def _plot_roc(report: dict):
    from matplotlib.figure import Figure

    key = "imu" if "imu" in report["points"][0] else "f_over_env"
    groups = list(dict.fromkeys(p[key] for p in report["points"]))
    fig = Figure(figsize=(11, 4.2), layout="constrained")
    roc, iso = fig.subplots(1, 2)
    for g in groups:
        pts = [p for p in report["points"] if p[key] == g]
        label = g.upper() if key == "imu" else f"F/σ_env = {g:g}"
        x = [p["pfa"][0] for p in pts]
        roc.plot(x, [p["pmd"][0] for p in pts], "o-", label=label)
        iso.plot(
            x,
            [p["correct_isolation_detected"][0] for p in pts],
            "o-",
            label=f"{label}, of detected",
        )
        iso.plot(
            x,
            [p["correct_isolation_all"][0] for p in pts],
            "x--",
            alpha=0.7,
            label=f"{label}, of all faulty",
        )
    roc.set(xlabel="P(FA) (system)", ylabel="P(MD)", title="ROC over node P(FA)")
    iso.set(
        xlabel="P(FA) (system)", ylabel="correct isolation", title="faulty sensor among suspects"
    )
    iso.axhline(0.95, color="grey", lw=0.8, ls=":")
    for ax in (roc, iso):
        ax.set_xlim(-0.002, PLOTTED_PFA + 0.005)  # the thesis's range; the rest is in the CSV
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    return fig
