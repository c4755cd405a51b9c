# rallypoint: every command a fresh machine needs. Python >= 3.11.
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin

.PHONY: run test test-fast lint bench setup setup-dev clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip

setup: $(BIN)/python
	$(BIN)/pip install --quiet -e .

setup-dev: $(BIN)/python
	$(BIN)/pip install --quiet -e '.[dev]'

# The main job: the 5-vehicle paper scenario as real processes over Zenoh.
run: setup
	$(BIN)/rallypoint up configs/paper-leaderless.toml

lint: setup-dev
	$(BIN)/ruff check src agents tests bench
	$(BIN)/ruff format --check src agents tests bench
	$(BIN)/mypy src
	$(BIN)/lint-imports --no-cache

# Everything, slow fleets included (CI runs this through .ci/run).
test: setup-dev lint
	$(BIN)/python -m pytest -q --durations=15

# While working: no lint, and no test that starts OS processes (marked in tests/conftest.py).
test-fast: setup-dev
	$(BIN)/python -m pytest -q -m "not slow and not processes"

bench: setup-dev
	$(BIN)/python bench/model_bench.py

clean:
	rm -rf $(VENV) runs build *.egg-info
