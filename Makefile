# make demo   — set up (first time) and run the default scenario
# make test   — set up (first time) and run the test suite
# make bench  — the speed benchmarks (printed numbers)
# make results — docs/results.md rendered from the tables in docs/results/*.json
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
# the suite's tests run in this many processes (pytest-xdist); each test keeps its own ports,
# run ids and temporary folders, so they do not meet
TEST_WORKERS ?= 2
export OMP_NUM_THREADS=1
export OPENBLAS_NUM_THREADS=1

.PHONY: setup demo test bench lint clean

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	touch $@

setup: $(VENV)/.installed

demo: setup
	$(PY) launch.py run

test: setup
	$(PY) -m pytest -n $(TEST_WORKERS)

bench: setup
	$(PY) benchmarks/bench_step.py

lint: setup
	$(PY) -m ruff check .

.PHONY: results
results: setup
	$(PY) benchmarks/make_results.py

clean:
	rm -rf $(VENV) *.egg-info .pytest_cache
