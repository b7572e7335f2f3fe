"""The spacecraft over many VHM steps: what its integrators carry (thesis HM_Update).

The integrators compute r = r0 + v0 dt + a dt²/2 from last step's position and
velocity. `integrator_carry` is the thesis's update: after step t

    r0 ← x̂ at the position node r (its WLS: GPS and the integrator's value)
    v0 ← v0 + â dt, â the WLS estimate at the acceleration node (the model has no
         velocity node, so velocity is integrated)

with their variances (`variance=True`: var(x̂_r) and var(v0) + dt² var(â), entering
the integrators' Q; `False`: r0, v0 taken as exact, the single-step study's reading,
so the integrator's value outweighs the GPS and position is dead-reckoned). With
`fix_every=N` the integrated values are reset every N steps from an external
navigation fix (`inputs` [B, T, 6]: r, v and `fix_sd`), the periodic update the
thesis asks for (§5.2) against integration error that builds up.

    carry = integrator_carry(model, params, fix_every=10)
    out = diagnose_series(model, readings, carry=carry, inputs=fix)
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ...model import CompiledModel
from ...timeseries import Carry
from .params import AXES, SpacecraftParams

__all__ = ["integrator_carry"]


def integrator_carry(
    model: CompiledModel,
    params: SpacecraftParams | None = None,
    *,
    variance: bool = True,
    fix_every: int | None = None,
    fix_sd: tuple[float, float] = (0.1, 0.001),
) -> Carry:
    """The integrators' r0, v0 carried between steps (module docstring).

    Args:
        model: a split-dynamics spacecraft model (`spacecraft_model()`).
        params: the vehicle: r0, v0 at step 0 and dt_vhm (default: the thesis's).
        variance: carry the variances into the integrators' Q (`Integrator.r0_var`).
        fix_every: reset r0, v0 from `inputs` (a navigation fix [r, v]) after every
            N-th step (steps N−1, 2N−1, …); None: never.
        fix_sd: σ of the fix's position and velocity (its variances after a reset).

    State: {"r", "v", "r_var", "v_var"}, each [B, 3].
    """
    p = SpacecraftParams() if params is None else params
    comps = [f"integrator_{ax}" for ax in AXES]
    missing = [c for c in comps if c not in model.component_names]
    if missing:
        raise ValueError(
            f"integrator_carry needs the split-dynamics model's integrators; {missing} "
            "are not in this model (spacecraft_model(split_dynamics=True))."
        )
    if fix_every is not None and (
        isinstance(fix_every, bool) or not isinstance(fix_every, int) or fix_every < 1
    ):
        raise ValueError(f"fix_every must be a positive number of steps or None; got {fix_every}.")
    a_idx = np.array([model.node_index(f"a{ax}") for ax in AXES])
    r_idx = np.array([model.node_index(f"r{ax}") for ax in AXES])
    dt = float(p.dt_vhm)
    sd_r, sd_v = (float(s) for s in fix_sd)

    def to_params(s):
        out = {}
        for k, c in enumerate(comps):
            out[c] = {"r0": s["r"][:, k], "v0": s["v"][:, k]}
            if variance:
                out[c] |= {"r0_var": s["r_var"][:, k], "v0_var": s["v_var"][:, k]}
        return out

    def update(s, step):
        a, var_a = step.estimate[:, a_idx], step.variance[:, a_idx]
        new = {
            "r": step.estimate[:, r_idx],
            "v": s["v"] + a * dt,
            "r_var": step.variance[:, r_idx],
            "v_var": s["v_var"] + var_a * dt**2,
        }
        if fix_every is None:
            return new
        fix = step.inputs
        reset = ((step.t + 1) % fix_every == 0) & jnp.all(jnp.isfinite(fix), axis=1)
        at = reset[:, None]
        return {
            "r": jnp.where(at, fix[:, :3], new["r"]),
            "v": jnp.where(at, fix[:, 3:], new["v"]),
            "r_var": jnp.where(at, sd_r**2, new["r_var"]),
            "v_var": jnp.where(at, sd_v**2, new["v_var"]),
        }

    zero = np.zeros(3)
    init = {
        "r": np.asarray(p.r0, float),
        "v": np.asarray(p.v0, float),
        "r_var": zero,
        "v_var": zero,
    }
    return Carry(init, to_params, update)
