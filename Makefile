# Two commands do all the set-up on a fresh machine: `make reproduce` and `make test`.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.flatswarm-installed

.PHONY: reproduce test lint typecheck docs pytest test-all bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[test,nmpc,runtime,plots,docs]"
	touch $(STAMP)

reproduce: $(STAMP)
	$(BIN)/flatswarm reproduce --out results

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks examples docs
	$(BIN)/ruff format --check src tests benchmarks examples docs/hooks.py

typecheck: $(STAMP)
	$(BIN)/mypy

# The documentation site (mkdocs.yml, docs/): strict, so a broken link or reference fails it.
docs: $(STAMP)
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict --site-dir site

pytest: $(STAMP)
	$(BIN)/pytest -q -m "not slow" -n 2

test: lint typecheck docs pytest

# The complete suite (what CI runs): lint, the type check, and every test, the slow ones too.
test-all: lint typecheck docs $(STAMP)
	$(BIN)/pytest -q -n 2

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_flatmap.py
	$(BIN)/python benchmarks/bench_simulation.py
	$(BIN)/python benchmarks/bench_network.py

clean:
	rm -rf $(VENV) results site .pytest_cache .mypy_cache .ruff_cache
