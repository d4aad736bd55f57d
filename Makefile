# Two commands do all the set-up on a fresh machine: `make reproduce` and `make test`.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.flatswarm-installed

.PHONY: reproduce test lint typecheck pytest test-all bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[test,nmpc,runtime,plots]"
	touch $(STAMP)

reproduce: $(STAMP)
	$(BIN)/flatswarm reproduce --out results

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks examples
	$(BIN)/ruff format --check src tests benchmarks examples

typecheck: $(STAMP)
	$(BIN)/mypy

pytest: $(STAMP)
	$(BIN)/pytest -q -m "not slow" -n 2

test: lint typecheck pytest

# The complete suite (what CI runs): lint, the type check, and every test, the slow ones too.
test-all: lint typecheck $(STAMP)
	$(BIN)/pytest -q -n 2

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_flatmap.py
	$(BIN)/python benchmarks/bench_simulation.py
	$(BIN)/python benchmarks/bench_network.py

clean:
	rm -rf $(VENV) results .pytest_cache .mypy_cache .ruff_cache
