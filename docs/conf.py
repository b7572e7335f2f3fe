"""Sphinx configuration: the API reference, built from the docstrings (`make docs`).

Sphinx because it is the scientific Python standard: numpy, scipy and JAX document their
APIs with it, autodoc reads the docstrings the code already has, and napoleon reads their
Google style (Args:, Returns:, Attributes:). The build is autodoc only: nothing executes.
"""

import re
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import scs_jax  # noqa: E402

project = "scs_jax"
author = "scs_jax contributors"
release = version = scs_jax.__version__

extensions = ["sphinx.ext.autodoc", "sphinx.ext.napoleon", "sphinx.ext.mathjax"]
exclude_patterns = ["_build"]
root_doc = "index"

# `name` in a docstring is a link when Sphinx knows the object, code otherwise.
default_role = "py:obj"
napoleon_google_docstring = True
napoleon_numpy_docstring = False
# Attributes: sections become fields of the class, not second object descriptions of
# the NamedTuple fields autodoc already lists (which would be duplicate-object warnings).
napoleon_use_ivar = True
autodoc_default_options = {"members": True, "member-order": "bysource"}
autodoc_typehints_format = "short"
autoclass_content = "class"
# A long signature is written one parameter a line.
python_maximum_signature_line_length = 88
add_module_names = False

# One page per module under api/, each picked up by api.rst's toctree glob. A page whose
# module is not in this checkout yet (the package is still growing) is left out of the
# build, so the reference builds before and after the module lands.
_package = Path(scs_jax.__file__).parent
for page in sorted(Path(__file__).parent.glob("api/*.rst")):
    module = _package / page.stem
    if page.stem != "scs_jax" and not (module.is_dir() or module.with_suffix(".py").exists()):
        exclude_patterns.append(f"api/{page.name}")

html_theme = "alabaster"
html_title = f"scs_jax {release}"


# The docstrings are written to read as plain text in `help()`: lists of "name: what it
# is" entries with hanging indents, and examples and formulas indented under a paragraph.
# Docutils reads a hanging indent as an error ("Unexpected indentation"), so before
# napoleon sees a docstring, its plain-text lists become bullet lists and its examples
# literal blocks. Google sections (Args:, Returns:, ...) are napoleon's and left alone.
_SECTIONS = re.compile(
    r"(Args|Arguments|Attributes|Example|Examples|Keyword Args|Note|Notes|Raises|"
    r"References|Returns|See Also|Warning|Warnings|Yields):$"
)
# |x| is an absolute value in these docstrings, never a substitution.
_BAR = re.compile(r"(`[^`]*`)|\|")


def _indent(line: str) -> int:
    return len(line) - len(line.lstrip())


def _items(lines: list[str]) -> list[str]:
    """A plain-text list (dedented, with hanging indents) as an RST bullet list."""
    out, k = [], 0
    while k < len(lines):
        head, body = lines[k], []
        k += 1
        while k < len(lines) and _indent(lines[k]) > 0:
            body.append(lines[k])
            k += 1
        out.append("- " + head)
        cut = min(_indent(b) for b in body) if body else 0
        body = [b[cut:] for b in body]
        if head.endswith(":") and sum(_indent(b) == 0 for b in body) > 1:
            out += [""] + ["  " + b for b in _items(body)] + [""]
        else:
            out += ["  " + b.strip() for b in body]
    return out


def _plain_to_rst(lines: list[str]) -> list[str]:
    out, k, section = [], 0, None
    while k < len(lines):
        line = lines[k]
        if not line.strip():
            out.append(line)
            k += 1
            continue
        base = _indent(line)
        if section is not None and base > section:  # inside a Google section: napoleon's
            out.append(line)
            k += 1
            continue
        section = base if _SECTIONS.match(line.strip()) else None
        para = [line]
        k += 1
        while k < len(lines) and lines[k].strip() and section is None:
            para.append(lines[k])
            k += 1
        listed = para[0].lstrip().startswith(("- ", "* ", ">>>"))  # already RST
        if len(para) > 1 and not listed and any(_indent(p) > base for p in para):
            out += [" " * base + p for p in _items([p[base:] for p in para])]
        else:
            out += para
        after = next((n for n in lines[k:] if n.strip()), None)
        if (
            section is None
            and not out[-1].endswith("::")
            and k < len(lines)
            and not lines[k].strip()
            and after is not None
            and _indent(after) > base
        ):
            out[-1] += ":" if out[-1].endswith(":") else " ::"
    return out


def _to_rst(app, what, name, obj, options, lines):
    lines[:] = [_BAR.sub(lambda m: m.group(1) or r"\|", n) for n in _plain_to_rst(lines)]
    if what in {"attribute", "data", "property"} and lines and ":" in lines[0]:
        # Napoleon reads "a: b" opening a property's docstring as "type: description";
        # here it is prose ("Default candidates: every component, ..."), and the type is
        # in the signature. An empty type before it keeps the sentence whole.
        lines[0] = ": " + lines[0]


def _skip_tuple_fields(app, what, name, obj, skip, options):
    # A NamedTuple's fields are in its signature (and its Attributes: section where it
    # has one); "Alias for field number 0" says nothing more.
    return True if (getattr(obj, "__doc__", None) or "").startswith("Alias for field") else None


def setup(app):
    app.connect("autodoc-process-docstring", _to_rst, priority=100)
    app.connect("autodoc-skip-member", _skip_tuple_fields)
