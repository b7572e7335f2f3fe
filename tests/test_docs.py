"""The API reference builds from the docstrings without a warning, and covers the API."""

import importlib
import inspect
import re
import types
import warnings
from pathlib import Path

import pytest

import scs_jax

sphinx_build = pytest.importorskip("sphinx.cmd.build")

DOCS = Path(__file__).parents[1] / "docs"
# The public modules, each on its own page (docs/api/NAME.rst); the ones still to come
# are checked once they exist.
PACKAGE = Path(scs_jax.__file__).parent
MODULES = [
    "stats",
    "parity",
    "suspensions",
    "montecarlo",
    "tuning",
    "jaxconfig",
    "notices",
    "persistence",
    "timeseries",
    "low_level",
    "hierarchy",
    "diagnosis",
    "analysis",
    "runtime",
    "studies",
    "timing",
] + [name for name in ("modes",) if (PACKAGE / name).is_dir() or (PACKAGE / f"{name}.py").exists()]


@pytest.fixture(scope="module")
def html(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("docs")
    args = ["-b", "html", "-W", "--keep-going", "-E", "-q", str(DOCS), str(out)]
    with warnings.catch_warnings():  # Sphinx's deprecations of its own internals (napoleon)
        warnings.simplefilter("ignore", DeprecationWarning)
        warnings.simplefilter("ignore", PendingDeprecationWarning)
        status = sphinx_build.build_main(args)
    assert status == 0, "Sphinx warned (-W); its messages are in the captured stderr"
    return out


def _ids(page: Path) -> set[str]:
    return set(re.findall(r'id="([^"]+)"', page.read_text()))


def test_top_level_page_documents_every_public_name(html):
    ids = _ids(html / "api" / "scs_jax.html")
    public = [
        name
        for name, value in vars(scs_jax).items()
        if not name.startswith("_") and not isinstance(value, types.ModuleType)
    ]
    assert {"diagnose", "Model", "ChiSquare", "Gain", "Diagnosis"} <= set(public)
    missing = [name for name in public if f"scs_jax.{name}" not in ids]
    assert not missing, f"add these to docs/api/scs_jax.rst: {missing}"


def _public(module) -> list[str]:
    names = getattr(module, "__all__", None)
    if names is None:  # a package that re-exports: its public non-module names
        names = [n for n, v in vars(module).items() if not n.startswith("_")]
        names = [n for n in names if not isinstance(getattr(module, n), types.ModuleType)]
    return list(names)


def test_each_public_module_has_its_page(html):
    top = _ids(html / "api" / "scs_jax.html")
    for name in MODULES:
        module = importlib.import_module(f"scs_jax.{name}")
        ids = _ids(html / "api" / f"{name}.html")
        assert f"module-scs_jax.{name}" in ids
        for member in _public(module):
            # A name that is also top-level (scs_jax.NodeStats) is documented once, there.
            documented = f"scs_jax.{name}.{member}" in ids or f"scs_jax.{member}" in top
            assert documented, f"docs/api/{name}.rst does not document {member}"


def test_pages_carry_the_docstrings(html):
    text = (html / "api" / "scs_jax.html").read_text()
    summary = inspect.getdoc(scs_jax.diagnose).splitlines()[0]
    assert summary.split("(")[0] in text  # "Detect and isolate faults for a batch ..."
    assert '<span class="pre">reverse=False</span></code> keeps only the forward' in text
    index = (html / "index.html").read_text()
    assert 'href="api/scs_jax.html"' in index or 'href="api.html"' in index
