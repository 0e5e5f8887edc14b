# marlspec: every target creates .venv on a fresh machine and installs what it needs.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
# The lock: exact versions and hashes of everything `make setup` installs (runtime, the ros, bag
# and dev extras, pip and the build backend). `make lock` refreshes it on purpose; see
# docs/design.md ("A lock for development and CI").
LOCK   := requirements/dev.lock
# torch (the QMIX agent): the CPU build that lies in WHEELS on this machine kind, locked apart
# from the universal lock because that build exists for Linux x86_64 and Python 3.11 only.
TORCH_LOCK := requirements/torch.lock
WHEELS ?= /opt/wheels
EXTRAS := dev ros bag plot
UV     := uv==0.13.8

.PHONY: setup lock demo test test-parallel test-serial lint typecheck unit bench clean

setup: $(STAMP)

$(STAMP): $(LOCK) $(TORCH_LOCK) pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --require-hashes --no-deps --find-links $(WHEELS) \
		-r $(LOCK) -r $(TORCH_LOCK)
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
	$(BIN)/uv pip compile requirements/torch.in -c $(LOCK) --find-links $(WHEELS) \
		--python-version 3.11 --python-platform x86_64-manylinux_2_28 --generate-hashes --quiet \
		--custom-compile-command 'make lock' --output-file $(TORCH_LOCK)
	@echo "$(LOCK) and $(TORCH_LOCK) refreshed: review the diff, then run 'make test' on a fresh venv"

demo: setup
	$(BIN)/marlspec demo-ros --episodes 3 --seed 0 --csv demo-action-age.csv
	$(BIN)/marlspec demo --episodes 5 --seed 0 --trace demo-trace.jsonl

lint: setup
	$(BIN)/ruff check src tests benchmarks conformance
	$(BIN)/ruff format --check src tests

typecheck: setup
	$(BIN)/mypy --strict src

# The suite in two workers, each test file in one of them: 12-13 minutes instead of 18-26 serially
# on 2 cores (docs/design.md); `make test-serial` runs it in one process.
unit: setup
	$(BIN)/python -m pytest -n 2 --dist loadfile

test-serial: lint typecheck setup
	$(BIN)/python -m pytest

test: lint typecheck unit

test-parallel: test

bench: setup
	$(BIN)/python benchmarks/bench_trainer.py
	$(BIN)/python benchmarks/bench_timeout.py
	$(BIN)/python benchmarks/breakdown.py
	$(BIN)/python benchmarks/bench_replay.py
	$(BIN)/python benchmarks/bench_ros.py
	$(BIN)/python benchmarks/bench_check.py
	$(BIN)/python benchmarks/bench_import.py
	$(BIN)/python benchmarks/bench_qmix.py
	$(BIN)/python benchmarks/bench_faults.py

clean:
	rm -rf $(VENV) build *.egg-info src/*.egg-info .mypy_cache .pytest_cache .ruff_cache demo-trace.jsonl
