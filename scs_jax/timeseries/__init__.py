"""Diagnosis over time: state carried from step to step, the trajectory as one scan.

The thesis's software ran SCS at every time step and stored each node's WLS estimate
and variance for the next (Appendix B, `HM_Update`): an integrator's r0, v0 are last
step's estimates. Here a `Carry` says what flows:

    carry = Carry(
        init={"r": r0, "v": v0},                            # pytree, [B, ...] or [...]
        params=lambda s: {"integrator_x": {"r0": s["r"][:, 0], ...}},  # state -> params
        update=lambda s, step: {...},                       # (state, Step) -> state
    )
    out = diagnose_series(model, readings, carry=carry)     # readings [B, T, n_sensors]

At step t the model runs with `params(state_t)` (merged with the fixed `params=`), and
`state_{t+1} = update(state_t, step_t)` reads that step's unsuspended results (`Step`:
node estimates and variances, rejects, readings, the step's exogenous `inputs`). Both
functions are pure JAX on [B, ...] arrays.

The state depends on detection only (the unsuspended run), as in the thesis, so the
kernel is: the whole trajectory's detection and state update as one `lax.scan`
(one-pass mode: the family detection kernel inside it; compile time does not depend on T),
batched over trajectories in fixed blocks; then every detected (trajectory, step) is
isolated in one flat batch by the mode's isolation, with the params of its step. Each
step's diagnosis is exactly `diagnose` of that step's readings and params. Other modes
(the global mode) run the same semantics as a loop over steps of their detection.

Persistence (m-of-n windows) and the metrics of time are `scs_jax.persistence`:
`SeriesDiagnosis.window("3-of-5")`. Monte Carlo over trajectories:
`scs_jax.montecarlo.run_series`.
"""

from ._diagnose import diagnose_series as diagnose_series
from ._types import Carry as Carry
from ._types import SeriesDiagnosis as SeriesDiagnosis
from ._types import Step as Step

__all__ = ["Carry", "SeriesDiagnosis", "Step", "diagnose_series"]
