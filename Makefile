# Quick start: `make run` (set up, then run the main job on the embedded default) and
# `make test` (set up, then run the test suite).  Both work on a fresh machine.
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
# `make run` installs the default dependencies only; `make test` (and bench, lint) install every extra.
BASE := $(VENV)/.installed-base
STAMP := $(VENV)/.installed

.PHONY: setup run test bench lint clean

$(BASE): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e .
	touch $(BASE)

$(STAMP): $(BASE)
	$(BIN)/pip install -q -e ".[all]"
	touch $(STAMP)

setup: $(STAMP)

run: $(BASE)
	$(BIN)/moth-ocp demo --out demo_output

test: $(STAMP)
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python -m benchmarks.throughput

lint: $(STAMP)
	$(BIN)/ruff check moth_ocp nets benchmarks tests tools
	$(BIN)/python tools/check_imports.py
	$(BIN)/mypy moth_ocp nets

clean:
	rm -rf $(VENV) demo_output
