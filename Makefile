# Two commands: `make demo` runs the embedded simulated lab, `make test` runs every test.
# Both create .venv when it is missing and install the project with its test extras.

PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
# Keep LSL on this machine (DESIGN.md): tests, CI and the demo use the shipped loopback config.
export LSLAPICFG := $(CURDIR)/app/data/lsl_loopback.cfg
PYTEST_ARGS ?=

.PHONY: demo test lint bench clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet -e '.[test]'
	$(VENV)/bin/rehabvr warmup
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/rehabvr demo

lint: $(STAMP)
	$(VENV)/bin/ruff check .

# pytest exits 5 when it collected no test: that is a broken suite, not a pass.
test: $(STAMP) lint
	$(PY) -m pytest $(PYTEST_ARGS); rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "pytest collected no tests: failing the suite"; exit 1; fi; exit $$rc

bench: $(STAMP)
	$(PY) -m pip install --quiet -e '.[test,bench]'
	for b in benchmarks/*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache
