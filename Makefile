# suturekit: `make run` (the default pipeline on the bundled sample pair) and `make test`.
# Both create .venv and install the project (with its C++ extension) when needed.

PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.suturekit-installed
NATIVE := $(wildcard plugins/*/*.cpp)

.PHONY: install run test lint bench clean

install: $(STAMP)

$(STAMP): pyproject.toml setup.py $(NATIVE)
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	# the CPU build of torch that lies on this disk; then the extras install nothing more for it
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e '.[train,dev,dask]'
	touch $(STAMP)

run: install
	$(VENV)/bin/suturekit run

test: install
	$(PY) -m pytest

lint: install
	$(PY) -m ruff check framework plugins src tests bench

bench: install
	$(PY) bench/filters.py && $(PY) bench/solvers.py && $(PY) bench/pipeline.py

clean:
	rm -rf build dist *.egg-info out .pytest_cache
