# eleg: `make demo` installs and runs the three 140 s simulations; `make test` runs the tests.
VENV ?= .venv
PY := $(VENV)/bin/python
ELEG := $(VENV)/bin/eleg
PYTHON ?= python3

.PHONY: install demo test test-slow lint bench clean

install: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	touch $@

demo: install
	$(ELEG) simulate --config sea
	$(ELEG) simulate --config mono
	$(ELEG) simulate --config bi

test: install
	$(PY) -m pytest

test-slow: install
	$(PY) -m pytest -m slow

lint: install
	$(VENV)/bin/ruff check eleg_cli tests benchmarks
	$(VENV)/bin/ruff format --check eleg_cli tests benchmarks
	$(VENV)/bin/lint-imports

bench: install
	$(PY) benchmarks/bench_simulate.py

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
