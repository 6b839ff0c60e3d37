# drift: every command a user needs. `make help` lists them.
#
# Set-up is one stamp: .venv/.installed is rebuilt when environment.lock or
# pyproject.toml changes. It creates .venv when missing, installs exactly the
# pinned, hash-checked packages of environment.lock, then drift itself
# (editable, no dependencies, no build isolation: its build backend,
# setuptools, is in the lock too).

PYTHON ?= python3

# One BLAS thread per process: the linear algebra here is many small matrices, for which
# OpenBLAS threads cost far more than they give on a shared 2-core machine (a 300-point GP fit
# took 3.9 s with threads and 0.17 s without). Parallelism comes from processes (learning runs,
# notebooks) and from drift's own threads over the covariance pairs (DRIFT_THREADS).
export OMP_NUM_THREADS ?= 1
export OPENBLAS_NUM_THREADS ?= 1
export MKL_NUM_THREADS ?= 1
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
JOBS ?= $(shell $(PYTHON) -c 'import os; print(os.cpu_count() or 1)')
PYTEST_ARGS ?=

# make sweep: the 1-D domain over the reverse-transfer logistic's B and x0
SWEEP_NOTEBOOK ?= notebooks/fig04_oned.py
SWEEP_GRID ?= B=100,400,1000 x0=0.01,0.02,0.05
SWEEP_SET ?= jobs=1 check_claims=False
SWEEP_METRIC ?= u0_replanned
SWEEP_OUT ?= out/sweep/$(basename $(notdir $(SWEEP_NOTEBOOK)))

# make lock: extra arguments for uv, e.g. LOCK_ARGS=--upgrade
LOCK_ARGS ?=

# make data: a local mirror directory of the registered datasets (optional), and what to fetch
DATA_MIRROR ?=
DATA_ARGS ?= --all

# make results: where the recomputed learning-run results go (a fresh, empty directory)
RESULTS_OUT ?= out/results

.PHONY: help setup figures results test test-full bench sweep lock data

help:
	@echo "make figures    execute every notebook (notebooks/*.py), write figures/"
	@echo "make results    recompute every stored result from scratch (into RESULTS_OUT), then the figures"
	@echo "make test       run the test suite (executes every notebook with smoke parameters)"
	@echo "make test-full  the test suite including tests marked slow"
	@echo "make bench      time the benchmark problems, print a Markdown table"
	@echo "make sweep      run $(SWEEP_NOTEBOOK) over SWEEP_GRID='$(SWEEP_GRID)'"
	@echo "make lock       regenerate environment.lock from pyproject.toml (uv)"
	@echo "make data       fetch the registered real-car datasets (DATA_MIRROR=DIR for a local mirror)"
	@echo "make setup      only create/update .venv"

$(STAMP): environment.lock pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --disable-pip-version-check --require-hashes -r environment.lock
	$(PY) -m pip install --disable-pip-version-check --no-deps --no-build-isolation -e .
	touch $@

setup: $(STAMP)

figures: $(STAMP)
	$(PY) -m drift notebooks --jobs $(JOBS)

# The committed results in data/results/ are ignored: every long computation is done again
# (docs/results-store.md), then the new store is checked.
results: $(STAMP)
	rm -rf $(RESULTS_OUT) && mkdir -p $(RESULTS_OUT)
	DRIFT_RESULTS=$(RESULTS_OUT) $(PY) -m drift notebooks --jobs $(JOBS)
	$(PY) -m drift results check --store $(RESULTS_OUT)
	@echo "recomputed results in $(RESULTS_OUT)/; to commit them, replace data/results/*.json and *.npz by them"

test: $(STAMP)
	$(PY) -m pytest $(PYTEST_ARGS)

test-full: $(STAMP)
	$(PY) -m pytest --run-slow $(PYTEST_ARGS)

bench: $(STAMP)
	$(PY) -m drift bench

sweep: $(STAMP)
	$(PY) -m drift sweep $(SWEEP_NOTEBOOK) $(addprefix --grid ,$(SWEEP_GRID)) \
		$(addprefix --set ,$(SWEEP_SET)) --metric $(SWEEP_METRIC) --out $(SWEEP_OUT) --jobs $(JOBS)

# Not tied to the stamp: the lock is made from pyproject.toml, before any install from it.
lock:
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	test -x $(VENV)/bin/uv || $(PY) -m pip install --disable-pip-version-check uv
	$(VENV)/bin/uv pip compile --quiet pyproject.toml --extra test --group build --universal \
		--generate-hashes --python-version 3.11 --custom-compile-command "make lock" \
		$(LOCK_ARGS) -o environment.lock

data: $(STAMP)
	$(if $(DATA_MIRROR),DRIFT_DATA_MIRROR="$(DATA_MIRROR)" )$(PY) -m drift data fetch $(DATA_ARGS)
