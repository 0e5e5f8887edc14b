# marlspec: every target creates .venv on a fresh machine and installs what it needs.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
# The lock: exact versions and hashes of everything `make setup` installs (runtime, the ros, bag
# and dev extras, pip and the build backend). `make lock` refreshes it on purpose; see
# docs/design.md ("A lock for development and CI").
LOCK   := requirements/dev.lock
EXTRAS := dev ros bag
UV     := uv==0.13.8

.PHONY: setup lock demo test lint typecheck unit bench clean

setup: $(STAMP)

$(STAMP): $(LOCK) pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --require-hashes --no-deps -r $(LOCK)
	$(BIN)/python -m pip install --quiet --no-deps --no-build-isolation -e .
	$(BIN)/python -m pip check
	touch $(STAMP)

# Resolve pyproject's ranges anew (every platform, Python 3.11 and later) and rewrite the lock.
lock:
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet '$(UV)'
	$(BIN)/uv pip compile pyproject.toml requirements/build.in $(addprefix --extra ,$(EXTRAS)) \
		--universal --python-version 3.11 --generate-hashes --quiet \
		--custom-compile-command 'make lock' --output-file $(LOCK)
	@echo "$(LOCK) refreshed: review the diff, then run 'make test' on a fresh venv"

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
