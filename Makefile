# Two commands set everything up on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV   ?= .venv
PY      = $(VENV)/bin/python
PTC     = $(VENV)/bin/ptc
STAMP   = $(VENV)/.installed

.PHONY: demo test test-fast lint bench bench-all accuracy clean bytecode

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test,fleet]'
	touch $(STAMP)

# ptc's modules compiled to bytecode, as a pip install of the wheel leaves them: where PYTHONDONTWRITEBYTECODE
# is set (this machine's environment) Python would otherwise compile ~125 modules again in every ptc process
# (~0.3 s of each start-up). A stale file is ignored by Python (it checks the source's time stamp).
bytecode: $(STAMP)
	$(PY) -m compileall -q ptc

demo: bytecode
	$(PTC) fit fixtures/demo/*.dng

# The full suite, as CI runs it (.ci/run): the layer contract, lint, types, then every test.
test: lint bytecode
	$(PY) -m pytest -q

# The inner loop: everything but the tests marked slow (under a minute).
test-fast: lint bytecode
	$(PY) -m pytest -q -m "not slow"

lint: $(STAMP)
	$(VENV)/bin/lint-imports --no-cache
	$(VENV)/bin/ruff check -q ptc tests bench tools
	$(VENV)/bin/mypy

# Benchmarks (not tests): speed against the decode floors, emva1288 and Siril, then --precision; the EMVA,
# darkframe and MSE results go into docs/benchmarks.md with bench_fit.py's tables (so it runs after them).
# Minutes, not seconds. `make bench-all` adds the accuracy run (`ptc bench`, another ~10 minutes).
bench: bytecode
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
