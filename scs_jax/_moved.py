"""Module paths that moved when the package was laid out by concept, kept for one release.

`import scs_jax.engine` (and the others below) still works: each old path is a thin
module that forwards every attribute, read or set, to the new home of that name, and
the first use of a name through it emits a `DeprecationWarning` that names the new
path. They go in the next release.
"""

from __future__ import annotations

import importlib
import sys
import types
import warnings

# old path -> the modules its names now live in, searched in order
MOVED: dict[str, tuple[str, ...]] = {
    "scs_jax.engine": ("scs_jax.diagnosis", "scs_jax.modes", "scs_jax.modes.one_pass"),
    "scs_jax.low_level_stage": ("scs_jax.low_level",),
    "scs_jax.montecarlo_series": ("scs_jax.montecarlo",),
    "scs_jax.isolability": ("scs_jax.analysis",),
    "scs_jax.explain": ("scs_jax.analysis",),
    "scs_jax.model_edit": ("scs_jax.model",),
    "scs_jax.reference_global": ("scs_jax.reference.global_",),
    "scs_jax.sharding": ("scs_jax.diagnosis",),
    "scs_jax.kernel_call": ("scs_jax.runtime", "scs_jax.modes.one_pass._kernel_call"),
    "scs_jax.demo": ("scs_jax.apps.spacecraft.demo",),
    "scs_jax.messages": (
        "scs_jax.modes.one_pass",
        "scs_jax.model",
        "scs_jax.modes.one_pass._messages",
    ),
    "scs_jax.families": ("scs_jax.model",),
    "scs_jax.flat": ("scs_jax.modes.one_pass._kernels",),
    "scs_jax.program": ("scs_jax.modes.one_pass._program",),
    "scs_jax.planned": ("scs_jax.modes.one_pass._planned",),
    "scs_jax.lanes": ("scs_jax.modes.one_pass._lanes",),
}


def _caller_level() -> int:
    """`warnings.warn`'s stacklevel of the first frame outside this module and the import
    machinery: the user's line, whose module the warning filters then see."""
    frame, level = sys._getframe(1), 1
    while frame is not None and (
        frame.f_code.co_filename == __file__ or frame.f_code.co_filename.startswith("<frozen")
    ):
        frame, level = frame.f_back, level + 1
    return level


class _Moved(types.ModuleType):
    """An old module path: attributes come from (and go to) the new modules."""

    def __init__(self, old: str, new: tuple[str, ...]):
        super().__init__(old, f"Moved: `{old}` is now {' / '.join(f'`{n}`' for n in new)}.")
        self.__dict__["_new"] = new
        self.__dict__["_warned"] = set()

    def _home(self, name: str):
        for new in self._new:
            module = importlib.import_module(new)
            if hasattr(module, name):
                return new, module
        raise AttributeError(
            f"module {self.__name__!r} has no attribute {name!r} (it moved to "
            f"{' / '.join(self._new)}, which have none either)"
        )

    def _warn(self, name: str, new: str) -> None:
        if name not in self._warned:
            self._warned.add(name)
            where = (
                f"{name} is internal now ({new})"
                if any(part.startswith("_") for part in new.split("."))
                else f"import {name} from {new} instead"
            )
            warnings.warn(
                f"{self.__name__} is deprecated: {where} (the old path goes in the next release).",
                DeprecationWarning,
                stacklevel=_caller_level(),
            )

    def __getattr__(self, name: str):
        if name.startswith("__"):
            raise AttributeError(name)
        new, module = self._home(name)
        self._warn(name, new)
        return getattr(module, name)

    def __setattr__(self, name: str, value) -> None:
        if name.startswith("__"):  # the module's own (e.g. `__warningregistry__`)
            return super().__setattr__(name, value)
        new, module = self._home(name)
        self._warn(name, new)
        setattr(module, name, value)

    def __dir__(self):
        return sorted({n for new in self._new for n in dir(importlib.import_module(new))})


def install() -> None:
    """Register every old path in `sys.modules` (nothing is imported until it is used)."""
    for old, new in MOVED.items():
        sys.modules.setdefault(old, _Moved(old, new))


def attribute(name: str):
    """`scs_jax.<name>` for an old top-level module path, or AttributeError."""
    old = f"scs_jax.{name}"
    if old in MOVED:
        return sys.modules[old]
    raise AttributeError(f"module 'scs_jax' has no attribute {name!r}")
