"""The gradient tuner: optax on the smooth surrogate −FOM, as a pure init/update pair
with a state (`gradient_tuner`), and `tune`, the driver that runs it.

**Constraint.** `max_system_pfa`: P(FA) plus `bound_z` binomial standard errors must not
exceed the bound. An augmented Lagrangian during the descent (value: the hard training
P(FA), gradient: the surrogate's), then a final common shift of the tuned logits
(bisection) until the hard P(FA) of calibration trials the optimizer never saw meets it:
a set's own P(FA) is optimistic once thresholds are fitted to it.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax import Array

from ._data import (
    TrialStats,
    TuneResult,
    _columns,
    _costs,
    _n_nominal,
    _pfa_upper,
    _split_nominal,
    _weights,
)
from ._surrogate import (
    Rates,
    TuningBatch,
    _float_dtype,
    _rates_prepared,
    _rates_prepared_jit,
    prepare,
)
from ._thresholds import AbstractThresholds, PfaLogits

_ADAM = optax.adam(0.1)  # one object, so repeated default calls share the compiled step


class TunerState(NamedTuple):
    """The gradient tuner's state: θ [n] (the tuned nodes' parameters), the optimizer's
    state, and the multiplier [] of the P(FA) bound (0 without one)."""

    theta: Array
    opt_state: optax.OptState
    multiplier: Array


class TunerStep(NamedTuple):
    """What one `update` saw: its loss [], the surrogate `Rates` at temperature τ, and the
    hard `Rates` (the engine's decisions on the same trials), both before the step."""

    loss: Array
    rates: Rates
    hard: Rates


class GradientTuner(NamedTuple):
    """A pair of pure functions, as an `optax.GradientTransformation`.

    init(θ [n]) -> TunerState.
    update(state, batch: TuningBatch, tau []) -> (TunerState, TunerStep): one optimizer
        step on −FOM (plus the bound's augmented Lagrangian term) at temperature `tau`
        on `batch` (`prepare(stats)`, its columns the nodes θ tunes), then θ projected
        into the parametrization's range.
    """

    init: Callable[[Array], TunerState]
    update: Callable[[TunerState, TuningBatch, Array], tuple[TunerState, TunerStep]]


def _step(theta, opt_state, mult, p, weights, tau, bound, *, param, optimizer, c1, c2):
    """One optimizer step on −FOM + ψ(g, mult): `bound` = (max P(FA), z, penalty) arrays.

    Without a requested bound the caller passes max P(FA) = 1, which every rate meets: the
    multiplier stays 0 and ψ adds nothing, and the two cases share one compilation.
    """
    limit, bound_z, penalty = bound
    n_nominal = jnp.sum(p.mode < 0).astype(theta.dtype)
    hard = _rates_prepared(param, theta, p, weights, None, c1, c2)

    def violation(pfa):
        # In FOM units (what a unit of P(FA) costs in Eq. 3.6), so the multiplier is O(1):
        # the FOM gained per unit of P(FA) allowed.
        ub = pfa + bound_z * jnp.sqrt(jnp.maximum(pfa * (1 - pfa), 0) / n_nominal)
        return c1 / (c1 + c2) * (ub - limit)

    def loss_fn(th):
        r = _rates_prepared(param, th, p, weights, tau, c1, c2)
        # The value is the hard training violation, the gradient the surrogate's: at a
        # large τ the surrogate P(FA) is far above the hard one and would inflate the
        # multiplier.
        g_soft = violation(r.pfa)
        g = jax.lax.stop_gradient(violation(hard.pfa) - g_soft) + g_soft
        # Augmented Lagrangian of the inequality g <= 0 (Bertsekas' ψ form).
        active = mult + penalty * g >= 0
        psi = jnp.where(active, mult * g + penalty / 2 * g**2, -(mult**2) / (2 * penalty))
        return psi - r.fom, (r, g)

    (loss, (r, g)), grad = jax.value_and_grad(loss_fn, has_aux=True)(theta)
    with jax.numpy_dtype_promotion("standard"):  # optax mixes Python floats and int32 counts
        updates, opt_state = optimizer.update(grad, opt_state, theta)
    new = param.project(optax.apply_updates(theta, updates))
    mult = jnp.maximum(mult + penalty * g, 0.0)
    return new, opt_state, mult, loss, r, hard


_step_jit = jax.jit(_step, static_argnames=("param", "optimizer", "c1", "c2"))


def gradient_tuner(
    weights: Sequence[float],
    *,
    param: AbstractThresholds | None = None,
    optimizer: optax.GradientTransformation | None = None,
    c1: float = 1.0,
    c2: float = 1.0,
    max_system_pfa: float | None = None,
    bound_z: float = 0.0,
    penalty: float = 10.0,
) -> GradientTuner:
    """The gradient tuner of `tune` as an optax-style `GradientTuner` (init, update).

    Arguments as `tune`'s; they are checked here, before anything is traced. Every
    tuner with the same `param`, `optimizer`, `c1` and `c2` shares one compiled step
    (per batch shape and dtype); the weights and the bound are array arguments.

        tuner = gradient_tuner(weights)
        batch = prepare(stats)
        state = tuner.init(PfaLogits().init(0.01, stats.n_nodes))
        for tau in np.geomspace(0.5, 0.05, 200):
            state, step = tuner.update(state, batch, jnp.asarray(tau))
    """
    param = PfaLogits() if param is None else param
    optimizer = _ADAM if optimizer is None else optimizer
    if not isinstance(optimizer, optax.GradientTransformation):
        raise ValueError(f"optimizer must be an optax.GradientTransformation; got {optimizer!r}.")
    if max_system_pfa is not None and not 0 < max_system_pfa < 1:
        raise ValueError(f"max_system_pfa must lie in (0, 1); got {max_system_pfa!r}.")
    if not (bound_z >= 0 and penalty > 0):
        raise ValueError(f"bound_z must be >= 0 and penalty > 0; got {bound_z!r}, {penalty!r}.")
    w_np = _weights(weights)
    c1, c2 = _costs(c1, c2)
    bound = (1.0 if max_system_pfa is None else float(max_system_pfa), bound_z, penalty)
    statics = dict(param=param, optimizer=optimizer, c1=c1, c2=c2)

    def init(theta: Array) -> TunerState:
        theta = jnp.asarray(theta)
        with jax.numpy_dtype_promotion("standard"):
            opt_state = optimizer.init(theta)
        return TunerState(theta, opt_state, jnp.zeros((), theta.dtype))

    def update(state: TunerState, batch: TuningBatch, tau: Array) -> tuple[TunerState, TunerStep]:
        dtype = state.theta.dtype
        w = jnp.asarray(w_np, dtype)
        bound_arrays = tuple(jnp.asarray(v, dtype) for v in bound)
        new, opt_state, mult, loss, r, hard = _step_jit(
            state.theta, state.opt_state, state.multiplier, batch, w, tau, bound_arrays, **statics
        )
        return TunerState(new, opt_state, mult), TunerStep(loss, r, hard)

    return GradientTuner(init, update)


def _tau_schedule(tau, steps: int) -> Callable[[int], float]:
    if callable(tau):
        return lambda i: float(tau(i))
    if np.ndim(tau) == 0:
        t0 = t1 = float(tau)
    else:
        t0, t1 = (float(t) for t in tau)
    if not (t0 > 0 and t1 > 0):
        raise ValueError(f"tau must be > 0 (a value or a (start, end) pair); got {tau!r}.")
    return lambda i: t0 * (t1 / t0) ** (i / max(steps - 1, 1))


def _calibrate(param, theta, p, weights, c1, c2, bound, bound_z):
    """Shift θ by one common s ≤ 0 (bisection) until the hard P(FA) of the calibration
    trials + bound_z·se ≤ bound. Returns (θ, s); s = 0 when it already holds."""
    n_nom = int(np.sum(np.asarray(p.mode) < 0))

    def ok(s):
        th = param.project(theta + s)
        q = float(_rates_prepared_jit(param, th, p, weights, None, c1, c2).pfa)
        return _pfa_upper(q, n_nom, bound_z) <= bound, th

    good, _ = ok(0.0)
    if good:
        return theta, 0.0
    lo, hi = -60.0, 0.0  # shifts of the logits; -60 reaches pfa_min from anywhere
    best = ok(lo)[1]
    for _ in range(40):
        mid = (lo + hi) / 2
        good, th = ok(mid)
        lo, hi, best = (mid, hi, th) if good else (lo, mid, best)
    return best, lo


_HISTORY = ("loss", "fom", "pfa", "pmd", "hard_fom", "hard_pfa", "hard_pmd", "multiplier")


def tune(
    data: TrialStats | Callable[[int], TrialStats],
    weights: Sequence[float],
    *,
    param: AbstractThresholds | None = None,
    init: Any = 0.01,
    optimizer: optax.GradientTransformation | None = None,
    steps: int = 200,
    tau: float | tuple[float, float] | Callable[[int], float] = (0.5, 0.05),
    c1: float = 1.0,
    c2: float = 1.0,
    max_system_pfa: float | None = None,
    bound_z: float = 0.0,
    penalty: float = 10.0,
    calibration: TrialStats | None = None,
) -> TuneResult:
    """Tune per-node thresholds by gradient descent on the surrogate −FOM.

    Args:
        data: a fixed training set, or `data(step) -> TrialStats` for fresh trials each
            step (same shapes every step: one compilation).
        weights: [n_modes] P(fault_k) (Eq. 3.4), normalised.
        param: `PfaLogits()` (SCS, default) or `LogThreshold()` (FT).
        init: initial P(FA) (or threshold), scalar or [n_nodes].
        optimizer: any `optax.GradientTransformation`; default `optax.adam(0.1)` (θ are
            logits: 0.1 moves a P(FA) by ~10 % per step).
        steps: optimizer steps.
        tau: surrogate temperature on the log scale: constant, (start, end) annealed
            geometrically, or a function of the step.
        c1, c2: FOM costs of false alarms and missed detections (Eq. 3.6).
        max_system_pfa: optional bound on the system P(FA): P(FA) + `bound_z` binomial
            standard errors must not exceed it. During the descent: an augmented
            Lagrangian (penalty parameter `penalty`) on the training P(FA). At the end,
            the tuned θ are shifted together, if needed, until the hard P(FA) of
            *calibration* trials meets it: thresholds tuned on a set fit its nominal
            trials, so that set's P(FA) is optimistic (it underestimates a held-out
            one), and a bound checked there would not hold on fresh trials.
        calibration: the trials for that final check (their nominal ones). Default:
            every other nominal trial of `data`, kept from the optimizer; with fresh
            trials, one more batch, `data(steps)`.

    Only nodes tested (dof ≥ 1) in some trial of the (first) batch are tuned; the others
    keep their initial values. Returns a `TuneResult` (the final iterate). A driver over
    `gradient_tuner`: the schedule, the tested columns, the history and the calibration.
    """
    t0 = time.perf_counter()
    param = PfaLogits() if param is None else param
    tuner = gradient_tuner(
        weights,
        param=param,
        optimizer=optimizer,
        c1=c1,
        c2=c2,
        max_system_pfa=max_system_pfa,
        bound_z=bound_z,
        penalty=penalty,
    )
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
        raise ValueError(f"steps must be an int >= 1; got {steps!r}.")
    schedule = _tau_schedule(tau, steps)
    fresh = callable(data)
    stats = data(0) if fresh else data
    if not isinstance(stats, TrialStats):
        raise ValueError(
            f"data must be a TrialStats or a function step -> TrialStats; got {stats!r}."
        )
    w = _weights(weights, stats)
    if max_system_pfa is not None and calibration is None and not fresh:
        stats, calibration = _split_nominal(stats)
    dtype = _float_dtype(stats)
    # Untested nodes drop out of the kernels altogether (here 19 of 47 nodes).
    tested = np.asarray(jnp.any(stats.dof > 0, axis=0))
    cols = np.flatnonzero(tested)
    full = np.array(param.project(param.init(init, stats.n_nodes).astype(dtype)))
    state = tuner.init(jnp.asarray(full[cols]))
    hist: dict[str, list] = {k: [] for k in ("step", "tau", *_HISTORY, "values")}
    batch = prepare(_columns(stats, cols), dtype)
    for i in range(steps):
        if fresh and i > 0:
            stats = data(i)
            _weights(w, stats)
            batch = prepare(_columns(stats, cols), dtype)
        tau_i = schedule(i)
        new, step = tuner.update(state, batch, jnp.asarray(tau_i, dtype))
        r, hard = step.rates, step.hard
        row = (step.loss, r.fom, r.pfa, r.pmd, hard.fom, hard.pfa, hard.pmd, state.multiplier)
        for k, v in zip(_HISTORY, row, strict=True):
            hist[k].append(float(v))
        hist["step"].append(i)
        hist["tau"].append(tau_i)
        full[cols] = np.asarray(state.theta)
        hist["values"].append(param.values(full))
        state = new
    theta, shift = state.theta, 0.0
    if max_system_pfa is not None:
        cal = data(steps) if fresh and calibration is None else calibration
        if _n_nominal(cal) == 0:
            raise ValueError("calibration holds no nominal trials.")
        w_arr = jnp.asarray(w, dtype)
        p_cal = prepare(_columns(cal, cols), dtype)
        costs = _costs(c1, c2)
        theta, shift = _calibrate(
            param, theta, p_cal, w_arr, *costs, float(max_system_pfa), float(bound_z)
        )
    hist["calibration_shift"] = [shift]
    full[cols] = np.asarray(theta)
    history = {k: np.asarray(v) for k, v in hist.items()}
    return TuneResult(
        param.values(full),
        full.copy(),
        param.test(jnp.asarray(full)),
        tested,
        history,
        time.perf_counter() - t0,
    )
