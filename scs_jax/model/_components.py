"""Components: the objects of a constraint model, and a small library of them.

A component joins nodes through *relations*. A relation is a pure JAX function of
some of the component's node values to one node value, plus a process-noise variance
Q (thesis Eq. 3.1). Forward relations map inputs to an output; reverse relations map
an output (and other inputs where needed) back to an input. Uncertainty is never
written by hand: the engine differentiates the same function with `jax.jacfwd`.

Writing a component is a few lines:

    class Square(AbstractComponent):
        name: str = eqx.field(static=True)
        inputs: tuple[str, ...] = eqx.field(static=True)
        outputs: tuple[str, ...] = eqx.field(static=True)

        def relations(self):
            (x,), (y,) = self.inputs, self.outputs
            return (Relation((x,), y, lambda v: v**2),)

Array fields of a component (physical parameters) may be overridden per trial by the
`params` argument of `diagnose`, e.g. an integrator's initial position.
"""

from __future__ import annotations

import abc
from collections.abc import Callable, Sequence
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

__all__ = ["AbstractComponent", "Adder", "Function", "Gain", "Linear", "Relation"]


class Relation(NamedTuple):
    """One constraint function of a component.

    Attributes:
        sources: node names read, in the order `fn` takes them.
        target: node name written.
        fn: `fn(*source_values) -> scalar`, pure JAX.
        q: process-noise variance added to the propagated variance: a constant, or
            `q(*source_values) -> scalar`.
    """

    sources: tuple[str, ...]
    target: str
    fn: Callable[..., Array]
    q: float | Callable[..., Array] = 0.0


class AbstractComponent(eqx.Module):
    """A component: named, with ordered input and output nodes, offering relations."""

    name: eqx.AbstractVar[str]
    inputs: eqx.AbstractVar[tuple[str, ...]]
    outputs: eqx.AbstractVar[tuple[str, ...]]

    @abc.abstractmethod
    def relations(self) -> tuple[Relation, ...]:
        """Every forward and reverse relation this component offers."""


def _nodes(names: str | Sequence[str], what: str, owner: str) -> tuple[str, ...]:
    names = (names,) if isinstance(names, str) else tuple(names)
    if not all(isinstance(n, str) for n in names):
        raise ValueError(f"Component {owner!r}: {what} must be node names (str); got {names!r}.")
    return names


def _check_q(q: float, owner: str) -> None:
    if not callable(q) and not (np.all(np.isfinite(q)) and np.all(np.asarray(q) >= 0)):
        raise ValueError(f"Component {owner!r}: q must be a finite variance >= 0; got {q!r}.")


class Gain(AbstractComponent):
    """y = k x, and the reverse x = y / k when k != 0 and `reverse` (the default).

    Q: `q` on the forward relation; the reverse carries q / k² (the same noise seen
    from the output side). `reverse=False` keeps only the forward relation, so no value
    flows from the output node back to the input (e.g. a command that the plant's
    response must not be checked against).
    """

    name: str = eqx.field(static=True)
    inputs: tuple[str, ...] = eqx.field(static=True)
    outputs: tuple[str, ...] = eqx.field(static=True)
    k: Array | float
    q: Array | float = 0.0
    reverse: bool = eqx.field(static=True, default=True)

    def __init__(
        self, name: str, input: str, output: str, k: float, q: float = 0.0, *, reverse: bool = True
    ):
        self.name = name
        self.inputs = _nodes(input, "input", name)
        self.outputs = _nodes(output, "output", name)
        if len(self.inputs) != 1 or len(self.outputs) != 1:
            raise ValueError(f"Gain {name!r} takes one input and one output node.")
        if not np.isfinite(k):
            raise ValueError(f"Gain {name!r}: k must be finite; got {k!r}.")
        _check_q(q, name)
        self.k, self.q = k, q
        self.reverse = bool(reverse) and bool(k != 0)

    def relations(self) -> tuple[Relation, ...]:
        (x,), (y,) = self.inputs, self.outputs
        fwd = Relation((x,), y, lambda u: self.k * u, self.q)
        if not self.reverse:
            return (fwd,)
        return fwd, Relation((y,), x, lambda v: v / self.k, self.q / self.k**2)


class Linear(AbstractComponent):
    """y = A x + b, with a reverse relation into input j from each output i where A[i, j] != 0.

    The reverse x_j = (y_i − b_i − Σ_{k≠j} A[i, k] x_k) / A[i, j] reads output i and the
    other inputs that row i involves. `q[i]` is output i's process noise; its reverse
    carries q[i] / A[i, j]². `reverse=False` keeps only the forward relations.

    Shapes: A [n_out, n_in], b [n_out], q [n_out].
    """

    name: str = eqx.field(static=True)
    inputs: tuple[str, ...] = eqx.field(static=True)
    outputs: tuple[str, ...] = eqx.field(static=True)
    A: Array
    b: Array
    q: Array
    pattern: tuple[tuple[bool, ...], ...] = eqx.field(static=True)
    reverse: bool = eqx.field(static=True)

    def __init__(
        self,
        name: str,
        inputs: Sequence[str],
        outputs: Sequence[str],
        A: ArrayLike,
        b: ArrayLike | None = None,
        q: ArrayLike = 0.0,
        *,
        reverse: bool = True,
    ):
        self.name = name
        self.inputs = _nodes(inputs, "inputs", name)
        self.outputs = _nodes(outputs, "outputs", name)
        A = np.asarray(A, dtype=float)
        shape = (len(self.outputs), len(self.inputs))
        if A.shape != shape:
            raise ValueError(
                f"Linear {name!r}: A has shape {A.shape} but the component has "
                f"{shape[0]} outputs and {shape[1]} inputs; A must be [n_out, n_in] = {shape}."
            )
        b = np.zeros(shape[0]) if b is None else np.asarray(b, dtype=float)
        q = np.broadcast_to(np.asarray(q, dtype=float), (shape[0],)).copy()
        if b.shape != (shape[0],):
            raise ValueError(f"Linear {name!r}: b must have shape ({shape[0]},); got {b.shape}.")
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(b))):
            raise ValueError(f"Linear {name!r}: A and b must be finite.")
        _check_q(q, name)
        self.A, self.b, self.q = A, b, q
        self.pattern = tuple(tuple(bool(a != 0) for a in row) for row in A)
        self.reverse = reverse

    def relations(self) -> tuple[Relation, ...]:
        rels = []
        for i, y in enumerate(self.outputs):
            rels.append(
                Relation(
                    self.inputs, y, lambda *x, i=i: jnp.stack(x) @ self.A[i] + self.b[i], self.q[i]
                )
            )
        if not self.reverse:
            return tuple(rels)
        for i, y in enumerate(self.outputs):
            row = [k for k, nz in enumerate(self.pattern[i]) if nz]
            for j in row:
                others = [k for k in row if k != j]
                rels.append(
                    Relation(
                        (y, *(self.inputs[k] for k in others)),
                        self.inputs[j],
                        lambda yv, *xo, i=i, j=j, others=tuple(others): (
                            (yv - self.b[i] - sum(self.A[i, k] * v for k, v in zip(others, xo)))  # noqa: B905
                            / self.A[i, j]
                        ),
                        self.q[i] / self.A[i, j] ** 2,
                    )
                )
        return tuple(rels)


def Adder(
    name: str, inputs: Sequence[str], output: str, q: float = 0.0, *, reverse: bool = True
) -> Linear:
    """y = Σ x_i, with every reverse x_j = y − Σ_{i≠j} x_i (thesis Fig. 3).

    `reverse=False` keeps only the forward sum. Returns a `Linear` with A = [1 … 1].
    """
    inputs = _nodes(inputs, "inputs", name)
    if len(inputs) < 2:
        raise ValueError(f"Adder {name!r} needs at least two input nodes; got {inputs!r}.")
    return Linear(name, inputs, (output,), np.ones((1, len(inputs))), q=q, reverse=reverse)


class Function(AbstractComponent):
    """Any user JAX function as a component.

    `fn(*inputs)` returns one scalar per output (a tuple when there are several).
    `reverse` lists extra relations (e.g. `Relation(("y",), "x", lambda y: y ** 0.5)`),
    each reading this component's nodes and writing one of its inputs.
    `q`: the forward relations' process noise, one constant or callable per output.
    """

    name: str = eqx.field(static=True)
    inputs: tuple[str, ...] = eqx.field(static=True)
    outputs: tuple[str, ...] = eqx.field(static=True)
    fn: Callable = eqx.field(static=True)
    q: tuple = eqx.field(static=True)
    reverse: tuple[Relation, ...] = eqx.field(static=True)

    def __init__(
        self,
        name: str,
        inputs: str | Sequence[str],
        outputs: str | Sequence[str],
        fn: Callable[..., Array | tuple[Array, ...]],
        q: float | Callable[..., Array] | Sequence[float | Callable[..., Array]] = 0.0,
        reverse: Sequence[Relation] = (),
    ):
        self.name = name
        self.inputs = _nodes(inputs, "inputs", name)
        self.outputs = _nodes(outputs, "outputs", name)
        qs = tuple(q) if isinstance(q, list | tuple) else (q,) * len(self.outputs)
        if len(qs) != len(self.outputs):
            raise ValueError(
                f"Function {name!r}: q needs one entry per output ({len(self.outputs)})."
            )
        for qi in qs:
            _check_q(qi, name)
        self.fn, self.q = fn, qs
        ports = set(self.inputs) | set(self.outputs)
        for r in reverse:
            if (
                not isinstance(r, Relation)
                or r.target not in self.inputs
                or not set(r.sources) <= ports
            ):
                raise ValueError(
                    f"Function {name!r}: each reverse entry must be a Relation from this "
                    f"component's nodes {sorted(ports)} to one of its inputs {self.inputs}; "
                    f"got {r!r}."
                )
        self.reverse = tuple(reverse)

    def relations(self) -> tuple[Relation, ...]:
        if len(self.outputs) == 1:
            fwd = (Relation(self.inputs, self.outputs[0], self.fn, self.q[0]),)
        else:
            fwd = tuple(
                Relation(self.inputs, y, lambda *x, i=i: self.fn(*x)[i], self.q[i])
                for i, y in enumerate(self.outputs)
            )
        return fwd + self.reverse


# What a user's relation did wrong when tracing it failed, by JAX's error class. The
# engine traces every relation (jit, vmap, jacfwd), so its inputs are tracers, not numbers.
_TRACE_HINTS = (
    (
        jax.errors.TracerArrayConversionError,
        "it called NumPy on a traced value: use jax.numpy (jnp) inside relation functions "
        "(jnp.sin, not np.sin), since the engine traces them under jit, vmap and jacfwd.",
    ),
    (
        jax.errors.TracerBoolConversionError,
        "it branched with a Python `if` (or `and`/`or`/`not`) on a traced value: use "
        "jnp.where(condition, value_if_true, value_if_false), which keeps both branches "
        "traceable.",
    ),
    (
        jax.errors.ConcretizationTypeError,
        "it turned a traced value into a Python number (float(), int(), or the math "
        "module): use jax.numpy (jnp) functions on the value itself.",
    ),
)


def explain_trace_error(exc: BaseException) -> str:
    """What to fix in a relation function whose tracing raised `exc`, then JAX's message.

    The engine traces relation functions with abstract scalars (first at `Model.build`,
    which puts this text in its ValueError), so code that needs a concrete number fails
    there. For JAX's tracer errors this names the usual cause and its fix; any other
    exception's message is returned unchanged.
    """
    for kind, hint in _TRACE_HINTS:
        if isinstance(exc, kind):
            return f"{hint} JAX said: {exc}"
    return str(exc)
