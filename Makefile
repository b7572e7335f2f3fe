# Two commands do all the set-up: `make demo` and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# XLA compiles are the slow part of a first run: keep them between runs.
export JAX_COMPILATION_CACHE_DIR ?= $(CURDIR)/.cache/jax

.PHONY: demo test lint docs clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e ".[dev,plot,notebooks]"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/python -m scs_jax.cli demo

# One worker per core, at most 4 (XLA compiles are single-threaded; ~2 GB each); each
# test file stays on one worker, so its kernels compile once.
test: $(STAMP)
	$(BIN)/python -m pytest -q -n auto --maxprocesses 4 --dist loadfile

lint: $(STAMP)
	$(BIN)/ruff check scs_jax tests benchmarks
	$(BIN)/ruff format --check scs_jax tests benchmarks
	$(BIN)/lint-imports

# The API reference from the docstrings (Sphinx autodoc); any warning fails the build.
docs: $(STAMP)
	$(BIN)/python -m sphinx -W --keep-going -E -b html docs docs/_build/html

clean:
	rm -rf $(VENV) results
