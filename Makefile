# Two commands set everything up on a fresh machine:
#   make demo   - create .venv if missing, install multicup with onnxruntime (torch pinned by constraints.txt),
#                 run the demo
#   make test   - same install plus the ray, serve, ros and viz extras (Ray trials, the ZeroMQ service, ROS bags, the 3D view), then ruff
#                 (lint) and the test suite with the library's doctests
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.multicup-installed
TEST_STAMP := $(VENV)/.multicup-test-extras
PYTEST_ARGS ?=

.PHONY: install demo test lint test-slow bench clean

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip

$(STAMP): pyproject.toml constraints.txt | $(PY)
	$(PY) -m pip install -q -c constraints.txt -e '.[dev,sim,onnx]'
	@touch $(STAMP)

install: $(STAMP)

# the tests also run the picking cell on a local Ray instance (the optional ray extra) and the planning
# service over ZeroMQ (the serve extra)
$(TEST_STAMP): $(STAMP)
	$(PY) -m pip install -q -c constraints.txt -e '.[dev,sim,onnx,ray,serve,ros,viz]'
	@touch $(TEST_STAMP)

demo: install
	$(VENV)/bin/multicup demo --out out/demo

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests

test: $(TEST_STAMP) lint
	$(PY) -m pytest $(PYTEST_ARGS)

test-slow: $(TEST_STAMP)
	$(PY) -m pytest -m slow $(PYTEST_ARGS)

bench: install
	$(VENV)/bin/multicup bench

clean:
	rm -rf out build dist src/*.egg-info .pytest_cache
