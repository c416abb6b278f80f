# Two commands set everything up on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV   ?= .venv
PY      = $(VENV)/bin/python
PTC     = $(VENV)/bin/ptc
STAMP   = $(VENV)/.installed

.PHONY: demo test test-fast lint bench bench-all accuracy clean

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

# Benchmarks (not tests): speed against the decode floors, emva1288 and Siril, then --precision; the EMVA,
# darkframe and MSE results go into docs/benchmarks.md with bench_fit.py's tables (so it runs after them).
# Minutes, not seconds. `make bench-all` adds the accuracy run (`ptc bench`, another ~10 minutes).
bench: $(STAMP)
	$(PY) -m pip install -q emva1288
	@uptime
	$(PY) bench/bench_emva.py --timing 3
	$(PY) bench/bench_darkframe.py --width 4000 --height 3000 --repeats 2 --skip-ccdproc --cache /tmp/ptc-darkbench-12mp
	$(PY) bench/bench_darkframe.py --repeats 2 --skip-ccdproc --cache /tmp/ptc-darkbench-24mp
	$(PY) bench/bench_darkframe_mse.py
	$(PY) bench/bench_fit.py
	$(PY) bench/bench_precision.py --docs docs/precision.md
	@uptime

bench-all: bench accuracy

accuracy: $(STAMP)
	$(PY) -m pip install -q emva1288
	$(PTC) bench -o docs/accuracy

clean:
	rm -rf $(VENV) build *.egg-info
