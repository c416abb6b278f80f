# Two commands set everything up on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV   ?= .venv
PY      = $(VENV)/bin/python
PTC     = $(VENV)/bin/ptc
STAMP   = $(VENV)/.installed

.PHONY: demo test test-fast lint bench accuracy clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test,fleet]'
	touch $(STAMP)

demo: $(STAMP)
	$(PTC) fit fixtures/demo/*.dng

# The full suite, as CI runs it (.ci/run): the layer contract, lint, types, then every test.
test: lint
	$(PY) -m pytest -q

# The inner loop: everything but the tests marked slow (under a minute).
test-fast: lint
	$(PY) -m pytest -q -m "not slow"

lint: $(STAMP)
	$(VENV)/bin/lint-imports --no-cache
	$(VENV)/bin/ruff check -q ptc tests bench tools
	$(VENV)/bin/mypy

# Benchmarks (not tests): speed against the read/decode floors, --precision, and accuracy against the
# statistical bound with the naive and EMVA 1288 peers. Minutes, not seconds.
bench: $(STAMP)
	$(PY) bench/bench_fit.py
	$(PY) bench/bench_precision.py --docs docs/precision.md
	$(MAKE) accuracy

accuracy: $(STAMP)
	$(PY) -m pip install -q emva1288
	$(PTC) bench -o docs/accuracy

clean:
	rm -rf $(VENV) build *.egg-info
