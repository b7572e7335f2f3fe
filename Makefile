# Two commands do all the set-up: `make demo` and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# XLA compiles are the slow part of a first run: keep them between runs.
export JAX_COMPILATION_CACHE_DIR ?= $(CURDIR)/.cache/jax

.PHONY: demo test lint clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e ".[dev,plot,notebooks]"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/python -m scs_jax.cli demo

test: $(STAMP)
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check scs_jax tests benchmarks
	$(BIN)/ruff format --check scs_jax tests benchmarks

clean:
	rm -rf $(VENV) results
