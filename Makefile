# marlspec: every target creates .venv on a fresh machine and installs what it needs.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: setup demo test lint typecheck unit bench clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev,ros,bag]'
	touch $(STAMP)

demo: setup
	$(BIN)/marlspec demo-ros --episodes 3 --seed 0 --csv demo-action-age.csv
	$(BIN)/marlspec demo --episodes 5 --seed 0 --trace demo-trace.jsonl

lint: setup
	$(BIN)/ruff check src tests benchmarks conformance
	$(BIN)/ruff format --check src tests

typecheck: setup
	$(BIN)/mypy --strict src

unit: setup
	$(BIN)/python -m pytest

test: lint typecheck unit

bench: setup
	$(BIN)/python benchmarks/bench_trainer.py
	$(BIN)/python benchmarks/bench_timeout.py
	$(BIN)/python benchmarks/breakdown.py
	$(BIN)/python benchmarks/bench_replay.py
	$(BIN)/python benchmarks/bench_ros.py
	$(BIN)/python benchmarks/bench_check.py

clean:
	rm -rf $(VENV) build *.egg-info src/*.egg-info .mypy_cache .pytest_cache .ruff_cache demo-trace.jsonl
