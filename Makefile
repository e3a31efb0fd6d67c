# Two entry points for a fresh machine: `make demo` (the main job) and `make test` (the test suite).
# Both create .venv and install everything they need, idempotently.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.sb3-cher-installed
DEMO_OUT ?= demo_output

.PHONY: setup demo test test-all lint docs bench clean

$(STAMP): setup.cfg pyproject.toml
	@# open3d needs libusb at import time (its wheel links libusb-1.0: ImportError libusb-1.0.so.0 without it, seen on Debian).
	@dpkg -s libusb-1.0-0 >/dev/null 2>&1 || { apt-get update -qq && apt-get install -y -qq libusb-1.0-0 libgomp1; }
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	@# Install the CPU build of torch before anything pulls a CUDA build.
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e ".[test,docs]"
	@touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/sb3-cher demo --output $(DEMO_OUT)

test: $(STAMP)
	$(PY) -m pytest -q -x --durations=15

test-all: $(STAMP)
	$(PY) -m pytest -q -m "" --durations=15

lint: $(STAMP)
	$(VENV)/bin/ruff check sb3_cher envs urdf tests benchmarks
	$(VENV)/bin/ruff format --check sb3_cher envs urdf tests benchmarks

docs: $(STAMP)
	$(VENV)/bin/sphinx-build -W -q -b html docs docs/_build/html

clean:
	rm -rf build dist *.egg-info docs/_build
