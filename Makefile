# Set-up, demo, tests and benchmarks. `make demo` and `make test` work on a fresh machine:
# both create the virtual environment first.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: setup demo test test-fast lint typecheck results-check pytest bench bench-quick clean

setup: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -c constraints.txt "torch==2.13.0"
	$(BIN)/python -m pip install --quiet -c constraints.txt -e ".[dev,viz,model,ingest,ray,live]"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/workbench demo --out demo_out

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

typecheck: $(STAMP)
	$(BIN)/mypy

# Two xdist workers, one test file each at a time (module fixtures are built once), the files in
# the order tests/conftest.py gives them (the slowest first); PYTEST_WORKERS=0 runs the suite in
# this process.
PYTEST_WORKERS ?= 2

pytest: $(STAMP)
	$(BIN)/pytest -n $(PYTEST_WORKERS) --dist loadfile --no-loadscope-reorder

# every document in docs/results/ current or marked historical (fast: no run is made)
results-check: $(STAMP)
	$(BIN)/workbench results check

test: lint typecheck results-check pytest

# The quick inner loop: lint, types and the tests not marked slow (tests/conftest.py NOT_FAST).
test-fast: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy
	$(BIN)/pytest -n $(PYTEST_WORKERS) --dist loadfile -m "not slow"

bench: $(STAMP)
	$(BIN)/python bench/bench_logfile.py
	$(BIN)/python bench/bench_sim.py
	$(BIN)/python bench/bench_ingest.py
	$(BIN)/python bench/bench_analysis.py
	$(BIN)/python bench/bench_model.py
	$(BIN)/python bench/bench_viz.py
	$(BIN)/python bench/bench_twin.py
	$(BIN)/python bench/bench_live.py
	$(BIN)/python bench/bench_scale.py
	$(BIN)/python bench/bench_mcaptools.py
	$(BIN)/python bench/bench_bigfile.py

bench-quick: $(STAMP)
	$(BIN)/python bench/bench_logfile.py --quick
	$(BIN)/python bench/bench_sim.py --quick
	$(BIN)/python bench/bench_ingest.py --quick
	$(BIN)/python bench/bench_analysis.py --quick
	$(BIN)/python bench/bench_model.py --quick
	$(BIN)/python bench/bench_viz.py --quick
	$(BIN)/python bench/bench_twin.py --quick
	$(BIN)/python bench/bench_live.py --quick
	$(BIN)/python bench/bench_scale.py --quick
	$(BIN)/python bench/bench_mcaptools.py --quick
	$(BIN)/python bench/bench_bigfile.py --quick

clean:
	rm -rf $(VENV) demo_out .mypy_cache .ruff_cache .pytest_cache
