"""The global mode: the whole model as one constraint system, one parity-space test.

Unknowns are the node values x [n_nodes]. Rows are residuals that vanish on a
consistent model:

- each component's forward relation (target among its outputs): x_t − f(x_sources),
  variance q (its process noise; a reverse relation restates the same constraint and
  adds nothing);
- each sensor: x_node − z, variance σ².

Per trial the weighted least-squares estimate is found by Gauss–Newton on the
`jax.jacfwd` linearization, and the thesis's parity test (Eqs. 2.3–2.8) is applied to
the whole system: with V a basis of the left null space of the Jacobian J (the parity
space, Vᵀ J = 0), the parity vector π = Vᵀ r has covariance C = Vᵀ diag(s) V, and

    D = πᵀ C⁻¹ π ~ χ²(dof),   dof = rank(C) = rows − rank(J) for noisy rows.

Exact rows (σ = 0 or q = 0) enter with zero variance, never as huge weights: they
shape the parity space and carry no noise. Every reading enters once, so shared
readings and loops are exact by construction.

A suspension removes rows (a component's constraints, a sensor's reading, a group's
members). All candidates come from one factorization per trial by the deletion
formula: with Bw = V L⁻ᵀ (C = L Lᵀ) and u = L⁻¹ π, removing rows R leaves

    D_R = ‖(I − P_R) u‖²,   dof_R = dof − rank(Bw[R]),

P_R the projector on the row space of Bw[R] (k × dof, k small). Nodes left
unobservable by a suspension need no special case. Linear models (J independent of
x and of the call's per-trial parameters, decided from the jaxpr) factor V once per
call on the host in float64, and each trial costs a Cholesky of the small C; a missing
reading's row is removed in the kernel by the deletion formula (`_missing`).
Other models take the general per-trial path: one SVD of the scaled Jacobian per trial,
every candidate by the same deletion formula from it; exact-only redundancies (two exact
sensors of one node) are re-solved per candidate.
"""

from __future__ import annotations

from typing import ClassVar, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ...consistency import ChiSquare
from .._base import AbstractMode, Detection, NodeStats
from .._blocks import blocks, padded_size
from ._general import _general_kernel
from ._reduced import elimination
from ._rows import System, _system, _varies, assembly, param_fields, system
from ._shared import _store
from ._shared import fast as _fast
from ._solve import _cached_basis, _reference

__all__ = ["GlobalParity", "System", "system"]

# --- the mode ---------------------------------------------------------------------


def _removed_rows(sys: System, masks: np.ndarray) -> np.ndarray:
    """[n, k] rows each mask removes, padded with n_rows; n and k rounded up (powers of
    two) so that candidate lists of nearby lengths share one compiled kernel (the extra
    masks remove nothing, and their columns are dropped)."""
    rows = [np.flatnonzero(mask[sys.row_object]) for mask in masks]
    k = padded_size(max(1, max(len(r) for r in rows)))
    out = np.full((padded_size(len(rows)), k), sys.n_rows, dtype=np.int32)
    for i, r in enumerate(rows):
        out[i, : len(r)] = r
    return out


class GlobalParity(AbstractMode):
    """The whole model as one least-squares constraint system and one χ² test.

    iterations: Gauss–Newton steps for models whose rows are nonlinear (a linear model
        needs one, and gets one). Suspensions are evaluated at the unsuspended
        linearization (exact for linear models).
    chunk: trials per kernel call (fixed shapes; compiled once per size).
    solver: "auto" (default): for a Jacobian that does not change between trials
        (linear models), one host factorization per call and every suspension by the
        deletion formula (rank-k downdates), missing readings removed by the same formula
        (trials grouped by their variances; a trial with variances of its own factors
        in the kernel); nonlinear models per
        trial. "per_trial": every trial its own factorization (the general path, for
        cross-checks and timing).
    deletion: True (default): a trial factored on its own gets every suspension by the
        deletion formula from that factorization (a k-row suspension costs an SVD of k
        rows, not a solve of the whole system). False: every suspension its own solve
        (masks as row weights), the reference the formula is checked against. Trials
        with an exact-only redundancy (two exact readings of one node) are always
        solved per suspension: the formula does not see those directions.
    eliminate: False (default): the general path fits the whole system. True: exact
        intermediate nodes (a node written by one exact relation, e.g. a grid's P and Q
        nodes) are solved for, not fitted: the same estimate, statistic and dof from a
        smaller system, every suspension by the deletion formula along its fault
        directions (about 5x faster per trial on the IEEE 14-bus grid). Experimental:
        on a multi-core CPU its compiled kernel has been seen to stall (XLA's threads
        waiting on each other) for some batches of the 14-bus grid at 16 trials and
        more; XLA_FLAGS="--xla_cpu_multi_thread_eigen=false" avoids it.
    relinearize: False (default): every suspension is solved at the unsuspended
        linearization (first order on a nonlinear model; a fault's own second-order
        residual stays in the suspended fit). True: each suspension runs its own
        `iterations` Gauss–Newton steps from there (exact at any fault size; costs
        `iterations` Jacobians per candidate and trial). Linear models: no difference.
        `scs.isolability(mode="global")` uses True: at vanishing noise the first-order
        residual of a fault would reject every suspension of a nonlinear model.
    """

    iterations: int = eqx.field(static=True, default=4)
    chunk: int = eqx.field(static=True, default=4096)
    solver: str = eqx.field(static=True, default="auto")
    relinearize: bool = eqx.field(static=True, default=False)
    deletion: bool = eqx.field(static=True, default=True)
    eliminate: bool = eqx.field(static=True, default=False)
    name: ClassVar[str] = "global"

    def __check_init__(self):
        if not isinstance(self.iterations, int) or self.iterations < 1:
            raise ValueError(
                f"GlobalParity: iterations must be an int >= 1; got {self.iterations!r}."
            )
        if self.solver not in ("auto", "per_trial"):
            raise ValueError(
                f"GlobalParity: solver must be 'auto' or 'per_trial'; got {self.solver!r}."
            )
        if not isinstance(self.eliminate, bool):
            raise ValueError(
                f"GlobalParity: eliminate must be True or False; got {self.eliminate!r}."
            )
        if not isinstance(self.deletion, bool):
            raise ValueError(
                f"GlobalParity: deletion must be True or False; got {self.deletion!r}."
            )
        if not isinstance(self.relinearize, bool):
            raise ValueError(
                f"GlobalParity: relinearize must be True or False; got {self.relinearize!r}."
            )
        if not isinstance(self.chunk, int) or self.chunk < 1:
            raise ValueError(f"GlobalParity: chunk must be an int >= 1; got {self.chunk!r}.")

    def test_names(self, model):
        return ("model",)

    def max_dof(self, model):
        return _system(model).n_rows

    def row_names(self, model):
        return _system(model).row_names

    def validate(self, model, test):
        if not isinstance(test, ChiSquare):
            raise ValueError(
                f"mode='global' runs the chi-square test of the whole model; got {test!r}. "
                "Fixed-threshold tests compare values at one node: use mode='one_pass'."
            )
        _system(model)

    # The work: host checks and routing, then the kernels.

    def _prepare(self, model, readings, params):
        sys = _system(model)
        dtype = readings.dtype
        eps = float(jnp.finfo(dtype).eps)
        finite = np.asarray(jnp.all(jnp.isfinite(readings), axis=1))
        ref = int(np.argmax(finite)) if finite.any() else 0
        p_ref = jax.tree.map(lambda a: a[ref], params)
        fields = param_fields(params)
        asm = assembly(model, dtype, fields)
        x_ref, J, s = _reference(model, asm, readings[ref], p_ref)
        J, s = np.asarray(J, np.float64), np.asarray(s, np.float64)
        # J carries the rounding of the batch's dtype: rank decisions use its eps.
        basis = _cached_basis(J, s, eps)
        if basis.rank == sys.n_rows or basis.b0.shape[1] + basis.exact_only == 0:
            names = [model.node_names[i] for i in np.flatnonzero(~basis.observable)]
            raise ValueError(
                f"mode='global': the model has no redundancy ({sys.n_rows} rows, rank "
                f"{basis.rank}): no reading can be checked against another, so nothing can be "
                "detected. "
                + (f"Unobservable nodes: {names}. " if names else "")
                + "Add sensors, or relations that tie the sensed nodes together."
            )
        linear = not _varies(model, fields, "jacobian")
        fast = linear and basis.exact_only == 0 and self.solver == "auto"
        elim = None
        if self.eliminate and not fast and not _varies(model, fields, "variance"):
            elim = elimination(sys.constraints, sys.n_rows, model.n_nodes, s)
        return sys, basis, fast, finite, eps, fields, asm, elim

    def _run(self, model, readings, params, masks, table, place, carry=None):
        """Detection arrays (masks None) or {"consistent": [B, n_masks]}, and the carry."""
        prep = self._prepare(model, readings, params) if carry is None else carry.prep
        sys, basis, fast, finite, eps, fields, asm, elim = prep
        if carry is not None:
            finite = carry.fast
        n = readings.shape[0]
        rows = None if masks is None else jnp.asarray(_removed_rows(sys, masks))
        out = {}
        todo = np.arange(n)
        lin = None
        if fast:
            # Every trial, missing readings included (rows without weight); the ones it
            # cannot represent go to the general path.
            idx = np.flatnonzero(finite) if carry is not None else np.arange(n)
            out, ok, lin = _fast(
                self,
                model,
                asm,
                readings,
                params,
                idx,
                basis,
                rows,
                table,
                eps,
                fields,
                carry,
                place,
            )
            todo = np.concatenate([idx[~ok], np.setdiff1d(np.arange(n), idx)])
        if todo.size:
            # A linear model converges in one Gauss–Newton step, unless its variances
            # depend on x: then they settle over the iterations, as on the fast path.
            its = 1 if fast and not _varies(model, fields, "variance") else self.iterations
            relin = self.iterations if self.relinearize and rows is not None else 0
            deletion = rows is not None and relin == 0 and self.deletion
            todo = np.sort(todo)
            static = (model, asm, its, relin, eps)
            args = (readings, params, rows, table, place, out)
            ok = self._blocks(_general_kernel, todo, (*static, deletion, elim), *args, general=True)
            if not ok.all():  # exact-only redundancies: each suspension re-solved
                self._blocks(
                    _general_kernel, todo[~ok], (*static, False, None), *args, general=True
                )
        if masks is not None:  # the padding masks' columns
            out = {
                k: v[:, : len(masks)] if k.startswith(("consistent", "masked")) else v
                for k, v in out.items()
            }
        routed = np.zeros(n, bool)
        routed[np.setdiff1d(np.arange(n), todo)] = True
        return out, _Carry(prep, routed, lin)

    def _blocks(
        self, kernel, idx, static, readings, params, rows, table, place, out, general=False
    ):
        ok_all = np.ones(idx.size, bool)
        if idx.size == 0:
            return ok_all
        size = min(self.chunk if not general else min(self.chunk, 256), padded_size(idx.size))
        pos = 0
        for block, take in blocks(idx, size):
            sub = place(jax.tree.map(lambda a, take=take: a[take], (readings, params)))
            res = kernel(*static, *sub, rows, table)
            res = jax.tree.map(lambda a, k=block.size: np.asarray(a)[:k], res)
            ok = res.pop("ok")
            ok_all[pos : pos + block.size] = ok
            _store(out, res, block, ok, readings.shape[0])
            pos += block.size
        return ok_all

    def detect(self, model, readings, params, test, table, place) -> Detection:
        out, carry = self._run(model, readings, params, None, table, place)
        nan = jnp.full((readings.shape[0], 1), jnp.nan, readings.dtype)
        tests = NodeStats(
            jnp.asarray(out["reject"])[:, None],
            jnp.asarray(out["statistic"])[:, None],
            jnp.asarray(out["dof"])[:, None],
            jnp.asarray(out["threshold"])[:, None],
            nan,
            nan,
        )
        return Detection(tests, jnp.asarray(out["estimate"]), jnp.asarray(out["residual"]), carry)

    def isolate(self, model, readings, params, masks, test, table, *, chunk, place, carry=None):
        # chunk is a static field: a new mode object, not tree_at (which sets leaves)
        mode = self
        if chunk is not None:
            mode = GlobalParity(
                self.iterations,
                int(chunk),
                self.solver,
                self.relinearize,
                self.deletion,
                self.eliminate,
            )
        out, _ = mode._run(model, readings, params, masks, table, place, carry)
        return out["consistent"]

    def statistics(self, model, readings, masks, *, params=None):
        """(D, dof), [batch, n_masks] each: the whole model's statistic under each
        suspension mask [n_masks, n_objects] (where `isolate` compares them with the
        thresholds). Readings [batch, n_sensors]."""
        from ..._validation import validate_params as _validate_params

        readings = jnp.asarray(readings)
        p = _validate_params(model, params, readings.shape[0])
        table = jnp.zeros((1, 1), readings.dtype)
        out, _ = self._run(model, readings, p, np.asarray(masks, bool), table, lambda t: t)
        return out["masked"], out["masked_dof"]


class _Carry(NamedTuple):
    """What isolation reuses from detection: the host factorization, which trials the
    fast path took, and their settled linearization (x0, r, s, missing rows), by trial."""

    prep: tuple
    fast: np.ndarray
    lin: tuple | None

    def take(self, rows: np.ndarray) -> _Carry:
        lin = None if self.lin is None else tuple(a[rows] for a in self.lin)
        return _Carry(self.prep, self.fast[rows], lin)
