# Every target creates/updates .venv itself (idempotent), so `make demo` and `make test` work on a
# fresh machine. The torch pin takes the CPU build on disk instead of a multi-GB CUDA wheel.
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp
PYTEST_WORKERS ?= 2

.PHONY: install test test-fast lint demo bench clean

$(STAMP): pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q torch==2.13.0 -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

# everything, the tests that train smoke-sized models included (what CI runs)
test: $(STAMP)
	OMP_NUM_THREADS=1 $(PY) -m pytest -n $(PYTEST_WORKERS) -q

# the inner loop: every test except those marked slow (they train a model)
test-fast: $(STAMP)
	OMP_NUM_THREADS=1 $(PY) -m pytest -n $(PYTEST_WORKERS) -q -m "not slow"

lint: $(STAMP)
	$(VENV)/bin/ruff check fusionlab tests benchmarks

# LiDAR-only beside fusion=conv_se, clean and misaligned, at a demo budget (conf/experiment/demo.yaml)
demo: $(STAMP)
	$(PY) -m fusionlab -m experiment=demo

# each script appends its row to benchmarks/results/; docs/benchmarks.md is rendered from them
bench: $(STAMP)
	$(PY) benchmarks/bench_data.py
	$(PY) benchmarks/bench_eval.py
	$(PY) benchmarks/bench_train.py
	$(PY) benchmarks/record.py

clean:
	rm -rf outputs/runs outputs/sweeps
