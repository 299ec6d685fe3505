VENV ?= .venv

.PHONY: setup demo test test-fast lint format bench
setup:
	bash scripts/setup.sh

demo: setup
	$(VENV)/bin/mixray demo --out out/demo

test: setup
	$(VENV)/bin/python -m pytest -q

# The inner loop: everything but the tests marked slow.
test-fast: setup
	$(VENV)/bin/python -m pytest -q -m "not slow"

lint: setup
	$(VENV)/bin/ruff check src tests scripts examples
	$(VENV)/bin/ruff format --check src tests scripts examples

format: setup
	$(VENV)/bin/ruff check --fix src tests scripts examples
	$(VENV)/bin/ruff format src tests scripts examples

bench: setup
	$(VENV)/bin/mixray bench --json out/bench.json
