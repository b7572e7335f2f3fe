"""Fig. 20, analytically: the system P(FA) of the Fig. 16 model's nominal node tests.

In a nominal trial (all thrusters ON, commands exact, SPEC §10.3) the Fig. 16 model
tests 28 nodes:

- c_i (command node): cmd_i and (T_i − Toff)/(Ton − Toff), dof 1;
- T_i (temperature node): temp_i and Toff + (Ton − Toff)·cmd_i, dof 1;
- a_k (acceleration): accel_k, ΣF/m and 2(r_k − r0 − v0 dt)/dt² from the GPS, dof 2;
- r_k (position): gps_k and r0 + v0 dt + accel_k dt²/2, dof 1.

Force nodes hold one value (the dynamics have no reverse relation). c_i's and T_i's
statistics are the same number, ((temp_i − Toff − (Ton − Toff) cmd_i) / σ)², for any
σ_cmd: a two-value node is scale-invariant. r_k is *nested* in a_k: in whitened
coordinates r_k's residual direction is orthogonal to a_k's mean direction, so
D_a = D_r + H with H ~ χ²₁ independent of D_r. With exact commands the 11 thruster
tests see only temperature noise and the three axes see disjoint noise (the y and z
thrust noises are uncorrelated: Σ d_y d_z = 0 over thrusters 4–11), so

    P_sys(p) = 1 − (1 − p)^11 · (1 − q(p))^3,   q(p) = P(D_r > t₁ or D_r + H > t₂)

with t_k = χ²⁻¹(1 − p | k) (`predicted_system_pfa`). q(p) ≈ 1.6 p, so the slope is
≈ 11 + 3 · 1.6 ≈ 16 at small p (14.6 fitted over 0.0005–0.01, the curve bends):
about five times the thesis's 2.9, which is what *three* independent tests would
give. `nominal_test_structure` checks these claims on the simulated trials.

A command σ S in the *model* alone (`cmd_model_sd`, commands simulated exact; SPEC
§10.3's other reading) scales the thruster tests' statistic by 0.0025 / (S² + 0.0025):
from S ≈ 0.06 they hardly fire and the three position tests are left, slope ≈ 3
(`scs_jax.studies.sigma_cmd`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy import integrate, stats

from ..apps.spacecraft.params import N_THRUSTERS
from ..model import CompiledModel
from ..modes import NodeStats

__all__ = ["nested_pair_pfa", "nominal_test_structure", "predicted_system_pfa"]


def nested_pair_pfa(pfa: float) -> float:
    """P(false alarm) of a dof-1 test nested in a dof-2 test at node P(FA) `pfa`.

    With G, H independent χ²₁ (G = D_r, G + H = D_a), t₁ = χ²⁻¹(1 − pfa | 1),
    t₂ = χ²⁻¹(1 − pfa | 2): P(G > t₁ or G + H > t₂) = pfa + ∫₀^t₁ f₁(g) S₁(t₂ − g) dg.
    """
    t1, t2 = stats.chi2.isf(pfa, 1), stats.chi2.isf(pfa, 2)
    inner, _ = integrate.quad(lambda g: stats.chi2.pdf(g, 1) * stats.chi2.sf(t2 - g, 1), 0, t1)
    return float(pfa + inner)


def predicted_system_pfa(pfa: float, n_plain: int = N_THRUSTERS, n_nested: int = 3) -> float:
    """System P(FA) of `n_plain` independent node tests and `n_nested` independent nested
    pairs, each at node P(FA) `pfa`: 1 − (1 − pfa)^n_plain · (1 − q)^n_nested.

    The Fig. 16 model with exact commands: 11 thruster tests (c_i ≡ T_i) and 3 axes
    (r_k nested in a_k). See the module docstring.
    """
    q = nested_pair_pfa(pfa) if n_nested else 0.0
    return float(1 - (1 - pfa) ** n_plain * (1 - q) ** n_nested)


def nominal_test_structure(model: CompiledModel, nodes: NodeStats) -> dict[str, Any]:
    """Which nodes a set of nominal trials tests, and how their tests depend on each other.

    Args:
        nodes: NodeStats of nominal trials, [n_trials, n_nodes] each (`Diagnosis.nodes`).

    Returns a dict: `tested` {node: dof} (nodes with ≥ 2 values in every trial);
    `duplicates`, classes of tested nodes whose statistics are equal in every trial
    (relative 1e-3); `nested`, pairs [dof-1 class, dof-2 class] where D₂ − D₁ ≥ 0 in
    every trial and behaves as a χ²₁ independent of D₁ (|corr| < 0.2, mean within 0.3
    of 1); `n_plain` and `n_nested`, the counts `predicted_system_pfa` takes;
    `max_abs_corr_between_groups`, the largest correlation of the statistics of two
    different groups (0 if the groups are independent, up to sampling noise).
    """
    dof = np.asarray(nodes.dof)
    d = np.asarray(nodes.statistic, dtype=float)
    names = model.node_names
    tested = [k for k in range(len(names)) if np.all(dof[:, k] >= 1)]
    classes: list[list[int]] = []
    for k in tested:
        for cls in classes:
            j = cls[0]
            if dof[0, j] == dof[0, k] and np.allclose(d[:, k], d[:, j], rtol=1e-3, atol=1e-6):
                cls.append(k)
                break
        else:
            classes.append([k])
    nested, used = [], set()
    for a, big in enumerate(classes):
        if dof[0, big[0]] != 2:
            continue
        for b, small in enumerate(classes):
            if b in used or dof[0, small[0]] != 1:
                continue
            diff = d[:, big[0]] - d[:, small[0]]
            if np.all(diff >= -1e-3 * (1 + d[:, big[0]])) and d.shape[0] > 2:
                corr = float(np.corrcoef(diff, d[:, small[0]])[0, 1])
                if abs(corr) < 0.2 and abs(diff.mean() - 1) < 0.3:
                    nested.append((b, a))
                    used.update((a, b))
                    break
    groups = [[c] for i, c in enumerate(classes) if i not in used]
    groups += [[classes[b], classes[a]] for b, a in nested]
    reps = [g[0][0] for g in groups]  # one statistic per group
    corr = np.corrcoef(d[:, reps].T) if len(reps) > 1 and d.shape[0] > 2 else np.eye(1)
    off = np.abs(corr - np.diag(np.diag(corr)))
    label = lambda cls: [names[k] for k in cls]  # noqa: E731
    return {
        "tested": {names[k]: int(dof[0, k]) for k in tested},
        "n_tested": len(tested),
        "duplicates": [label(c) for c in classes if len(c) > 1],
        "nested": [[label(classes[b]), label(classes[a])] for b, a in nested],
        "n_plain": len(classes) - 2 * len(nested),
        "n_nested": len(nested),
        "n_independent": len(groups),
        "max_abs_corr_between_groups": float(np.nanmax(off)) if off.size else 0.0,
    }
