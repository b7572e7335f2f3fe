"""The package's layout holds (docs/architecture.rst): the import layers (import-linter,
the contracts in pyproject.toml), no import circle, no private module or name used
across packages, at most 12 modules at the top level, none over 400 lines; and the old
module paths still work, with a DeprecationWarning that names the new one."""

import ast
import importlib
import re
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PKG = ROOT / "scs_jax"


def _name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_name(p): p for p in PKG.rglob("*.py")}
PACKAGES = {m for m, p in MODULES.items() if p.name == "__init__.py"}


def _private(s: str) -> bool:
    return s.startswith("_") and not s.startswith("__")


def _within(module: str, unit: str) -> bool:
    return module == unit or module.startswith(unit + ".")


def _module_owner(target: str) -> str | None:
    """The package a private module belongs to (`scs_jax.modes.one_pass` for
    `scs_jax.modes.one_pass._mode`); None for a public path. A private module at the top
    level (`scs_jax._validation`) belongs to the whole package."""
    parts = target.split(".")
    for i, s in enumerate(parts[1:], 1):
        if _private(s):
            return ".".join(parts[:i])
    return None


def _name_owner(module: str) -> str:
    """Where a private name of `module` may be used: its package (a top-level module
    keeps its private names to itself)."""
    if module in PACKAGES:
        return module
    parent = module.rsplit(".", 1)[0]
    return module if parent == "scs_jax" else parent


def _absolute(me: str, is_pkg: bool, level: int, module: str | None) -> str:
    if level == 0:
        return module or ""
    parts = me.split(".")[: None if is_pkg else -1]
    parts = parts[: len(parts) - (level - 1)]
    return ".".join(parts + ([module] if module else []))


def private_uses(path: Path, library: bool) -> list[str]:
    """Imports (and attributes of imported modules) that reach a private module or name
    of another package. Outside the library (tests, benchmarks) the one private module
    allowed is `scs_jax._testing`."""
    me = _name(path) if library else ""
    label = path.relative_to(ROOT) if path.is_relative_to(ROOT) else path.name
    tree = ast.parse(path.read_text())
    found, modules = [], {}

    def module_ok(target):
        owner = _module_owner(target)
        if owner is None:
            return True
        return _within(me, owner) if library else target == "scs_jax._testing"

    def name_ok(module, name):
        return not _private(name) or (library and _within(me, _name_owner(module)))

    def check(line, module, name):
        full = f"{module}.{name}"
        if full in MODULES:
            if not module_ok(full):
                found.append(f"{label}:{line}: module {full}")
            return full
        if not module_ok(module):
            found.append(f"{label}:{line}: {name} from module {module}")
        elif not name_ok(module, name):
            found.append(f"{label}:{line}: private name {full}")
        return None

    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            base = _absolute(me, path.name == "__init__.py", node.level, node.module)
            if base.startswith("scs_jax"):
                for a in node.names:
                    if (full := check(node.lineno, base, a.name)) is not None:
                        modules[a.asname or a.name] = full
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("scs_jax"):
                    if not module_ok(a.name):
                        found.append(f"{label}:{node.lineno}: module {a.name}")
                    modules[a.asname or "scs_jax"] = a.name if a.asname else "scs_jax"
    for node in ast.walk(tree):
        if (
            isinstance(node, ast.Attribute)
            and isinstance(node.value, ast.Name)
            and node.value.id in modules
            and _private(node.attr)
        ):
            check(node.lineno, modules[node.value.id], node.attr)
    return found


def test_import_layers_hold():
    lint = Path(sys.executable).parent / "lint-imports"
    out = subprocess.run([str(lint)], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stdout[-4000:] + out.stderr[-2000:]
    assert "0 broken" in out.stdout


def test_no_import_circle_between_modules():
    # import-linter's layers rule out circles between packages; this one looks inside
    # them too (module to module, lazy imports included, annotations-only imports not).
    import grimp

    graph = grimp.build_graph("scs_jax", exclude_type_checking_imports=True)
    edges = {m: graph.find_modules_directly_imported_by(m) for m in graph.modules}
    circles = []
    for start in sorted(edges):
        # a module on a circle reaches itself
        seen, todo = set(), list(edges[start])
        while todo:
            m = todo.pop()
            if m == start:
                circles.append(start)
                break
            if m not in seen:
                seen.add(m)
                todo.extend(edges[m])
    assert not circles, circles


def test_no_private_module_or_name_is_used_across_packages():
    # `scs_jax._testing` is the one window into the internals, for the tests.
    library = [p for p in sorted(PKG.rglob("*.py")) if p != PKG / "_testing.py"]
    found = [f for p in library for f in private_uses(p, library=True)]
    for folder in ("tests", "benchmarks"):
        for p in sorted((ROOT / folder).rglob("*.py")):
            found += private_uses(p, library=False)
    assert not found, "\n".join(found)


def test_the_checker_sees_a_private_import(tmp_path):
    # The check above must be able to fail: a test importing a private module, a
    # private name, or a module's private attribute is caught.
    bad = tmp_path / "test_bad.py"
    bad.write_text(
        "from scs_jax.modes.one_pass import _mode\n"
        "from scs_jax.montecarlo import _run\n"
        "from scs_jax.stats import _broadcast\n"
        "import scs_jax.stats as st\n"
        "st._broadcast\n"
        "from scs_jax._testing import one_pass\n"
    )
    found = private_uses(bad, library=False)
    assert len(found) == 4, found


def test_few_top_level_modules_and_none_long():
    top = sorted(p.name for p in PKG.glob("*.py") if p.name != "__init__.py")
    assert len(top) <= 12, top
    long = {m: n for m, p in MODULES.items() if (n := len(p.read_text().splitlines())) > 400}
    assert not long, long


@pytest.mark.parametrize(
    ("old", "name", "new"),
    [
        ("scs_jax.engine", "diagnose", "scs_jax.diagnosis"),
        ("scs_jax.engine", "propagate", "scs_jax.modes.one_pass"),
        ("scs_jax.low_level_stage", "LowLevelStage", "scs_jax.low_level"),
        ("scs_jax.montecarlo_series", "run_series", "scs_jax.montecarlo"),
        ("scs_jax.isolability", "linear_suspects", "scs_jax.analysis"),
        ("scs_jax.explain", "explain", "scs_jax.analysis"),
        ("scs_jax.model_edit", "sensors_of", "scs_jax.model"),
        ("scs_jax.reference_global", "fit", "scs_jax.reference.global_"),
        ("scs_jax.sharding", "shard_trials", "scs_jax.diagnosis"),
        ("scs_jax.kernel_call", "in_threads", "scs_jax.runtime"),
        ("scs_jax.demo", "demo", "scs_jax.apps.spacecraft.demo"),
        ("scs_jax.families", "families", "scs_jax.model"),
        ("scs_jax.messages", "relation_output", "scs_jax.modes.one_pass"),
        ("scs_jax.planned", "best_schedule", "scs_jax.modes.one_pass._planned"),
        ("scs_jax.kernel_call", "CPU_OPTIONS", "scs_jax.modes.one_pass._kernel_call"),
    ],
)
def test_old_module_paths_work_and_warn(old, name, new):
    module = importlib.import_module(old)
    module._warned.discard(name)
    said = f"{name} is internal now ({new})" if "._" in new else f"import {name} from {new} "
    with pytest.warns(DeprecationWarning, match=re.escape(said)) as got:
        value = getattr(module, name)
    assert value is getattr(importlib.import_module(new), name)
    assert got[0].filename == __file__  # the user's line, not the import machinery


def test_an_old_path_by_import_statement_and_attribute():
    import scs_jax

    sys.modules["scs_jax.engine"]._warned.discard("diagnose")
    with pytest.warns(DeprecationWarning, match="scs_jax.engine is deprecated"):
        from scs_jax.engine import diagnose
    assert diagnose is scs_jax.diagnose
    assert scs_jax.engine is sys.modules["scs_jax.engine"]
    assert callable(scs_jax.isolability) and callable(scs_jax.explain)  # still the functions
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        scs_jax.nope  # noqa: B018


def test_the_one_pass_oracle_names_at_the_old_reference_path():
    from scs_jax import reference

    with pytest.warns(DeprecationWarning, match="from scs_jax.reference.one_pass"):
        assert reference.diagnose is reference.one_pass.diagnose


def test_setting_through_an_old_path_reaches_the_new_module(monkeypatch):
    from scs_jax import runtime

    old = importlib.import_module("scs_jax.kernel_call")
    monkeypatch.setattr(runtime, "THREADS", runtime.THREADS)  # restored afterwards
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        old.THREADS = 1
    assert runtime.THREADS == 1
