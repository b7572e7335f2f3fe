"""Low-level FDI on redundant sensors of one quantity (thesis §3.1.2, Fig. 9; Sturza; App. A).

Redundant sensors of one quantity are checked among themselves before their reading goes
to the constraint model: a single faulty sensor is isolated and dropped, and SCS sees the
set as one sensor carrying the fused value and its variance. A set whose inconsistency no
single sensor explains (e.g. a common-cause failure) is passed up whole, marked suspect,
for constraint suspension to isolate.

Per trial, over the m_a available sensors (NaN = missing), with w_i = 1/σ_i² (H = ones):

    x̂ = Σ w_i z_i / Σ w_i,  var(x̂) = 1 / Σ w_i                (Eqs. 2.2, 2.3)
    D = Σ w_i (z_i − x̂)²,  dof = m_a − 1                       (Eq. 2.8)
    reject = dof ≥ 1 and D > T(pfa, dof) = χ²cdf⁻¹(1 − pfa | dof)  (Eq. 2.13)

Leave-one-out isolation: D_−j, x̂_−j, var_−j are the same over the available sensors other
than j. Sensor j *explains* a rejection when the others pass, dof_−j ≥ 1 and
D_−j ≤ T(isolate_pfa, dof_−j); so isolation needs at least 3 available sensors. If several
explain, the one with the largest normalized residual r_j = |z_j − x̂_−j| / sqrt(σ_j² +
var_−j) is chosen: D = D_−j + r_j², so this is the one whose removal leaves the most
consistent set, the maximum-likelihood single-fault hypothesis (ties: lowest index).

Expected performance of a bias b on sensor j (all m sensors available):

    λ = b² w_j (1 − w_j / Σ w_i) = (b² / σ_j²) S_jj              (Eq. A.20)
      = b² (m − 1) / (m σ²) for equal σ                         (Eq. A.23, Sturza)
    P(MD) = χ²ncdf(T(pfa, m − 1) | m − 1, λ)                    (Eq. 3.3)

with S = I − H (Hᵀ W H)⁻¹ Hᵀ W the parity projection (Eq. 2.7).

Shapes: readings [B, m] (m ≥ 2), sigma [m], pfa scalar; every `LowLevel` field is [B].
Choices: statistic, dof, threshold and reject describe the whole available set; a set
with dof = 0 has T = +inf and never rejects; isolation runs only on a rejected set, so
with fewer than 3 available sensors (a duplex) a rejection always gives `suspect_set`;
an isolated sensor's removal is final (the others were tested at `isolate_pfa`, not
re-tested at `pfa`); with no sensor available, fused = NaN and fused_var = +inf, i.e. a
missing reading for the constraint model.

The stage of Fig. 9 on a whole model (`LowLevelStage`, `_stage`):

    stage = LowLevelStage(model, {"accel_ax": ("accel_x", "accel2_x")}, pfa=0.01)
    staged = stage.diagnose(readings, pfa=0.01)   # readings [B, model.n_sensors]
    staged.suspect_names(0)                        # e.g. ["accel_x", "accel2_x"]

"Low level sensor checks save computation by isolating single sensor failures before the
SCS algorithm is initiated." Each set of redundant sensors of one quantity (≥ 2 sensors,
all at one node) is checked among itself by `low_level.redundant_check` (parity test at
`pfa`, leave-one-out isolation at `isolate_pfa`); a faulty sensor it isolates is dropped,
and SCS runs on the *reduced model*: the same components, the other sensors, and each
set replaced by one sensor named after the set, at the set's node, reading the set's
fused (WLS) value, NaN when none of the set is available.

Combination, per trial (every array leads with the batch axis B):

- detected = some set rejects OR SCS on the reduced model detects.
- suspects [B, n_candidates] over the full model's single candidates (its components,
  sensors and groups, `model.candidate_names`): a sensor the low level isolated; every
  sensor of a set that rejected without isolating one (`suspect_set`); every sensor of a
  set whose fused sensor is an SCS suspect; and every other SCS suspect by name (a group
  of the reduced model is the full model's group of that name). A low-level isolation
  does not stop SCS: its suspects on that trial count too.
- Only available (non-NaN) sensors of a set become suspects: suspending a missing
  sensor changes nothing, so the flat engine never names one either.

σ of the fused sensor, exact per trial. The engine takes one σ per sensor, but the fused
value's σ depends on which sensors of the set fed it: 1/sqrt(Σ 1/σ_i²) over the
sensors that remain (available and not isolated), the `fused_var` of the check. The
reduced model carries the whole set's fused σ, right for complete readings with nothing
isolated (every duplex trial with all its readings: a duplex never isolates). Trials
where some set lost a sensor are diagnosed again on a copy of the reduced model with
those sets' smaller-set σ (only `sensor_sigma` changes, as in `CompiledModel.with_sigma`:
same structure, same compiled kernels), one call per distinct pattern of remaining
sensors (a handful; its trials padded to a power of two so that batch shapes, hence
compilations, stay few), and their rows replace those of the first run (which keeps the
whole batch, one shape; those trials cost two diagnoses). So every trial is diagnosed
with the σ its fused value has. A set with no sensor left gives a missing reading,
whose σ does not matter.

Choices: sets are validated when the stage is built (disjoint, ≥ 2 sensors of the
model at one node, σ > 0, a set name new to the model, no group holding part of a set:
the reduced model could not suspend part of one sensor); only the "singles" candidates;
other keyword arguments (`pfa`, `test`, `params`, `mode`, `chunk`, ...) go to
`scs_jax.diagnose` on the reduced model unchanged (its nodes and components are the full
model's, so a {node: pfa} or a params dict keeps its meaning).
"""

from ._redundant import LowLevel as LowLevel
from ._redundant import expected_detection as expected_detection
from ._redundant import expected_lambda as expected_lambda
from ._redundant import redundant_check as redundant_check
from ._stage import LowLevelStage as LowLevelStage
from ._stage import StagedDiagnosis as StagedDiagnosis

__all__ = [
    "LowLevel",
    "LowLevelStage",
    "StagedDiagnosis",
    "expected_detection",
    "expected_lambda",
    "redundant_check",
]
