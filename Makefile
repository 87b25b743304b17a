# eleg: `make demo` installs and runs the main job (optimize, simulate, analyze, report); `make test` runs the tests.
VENV ?= .venv
PY := $(VENV)/bin/python
ELEG := $(VENV)/bin/eleg
PYTHON ?= python3
# uv installs into the venv (pip bootstraps it): a cold install in ~35 s where pip took ~85 s;
# compiled to bytecode as pip does, or every start compiles what it imports where
# PYTHONDONTWRITEBYTECODE is set
PIP := UV_COMPILE_BYTECODE=1 VIRTUAL_ENV=$(abspath $(VENV)) $(VENV)/bin/uv pip

.PHONY: install install-dev demo test test-slow lint docs bench bench-realtime clean

# eleg and its runtime dependencies: what `make demo` (and a user) needs
install: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q uv
	$(PIP) install -q -e .
	touch $@

# plus the test and lint tools (the dev extra: pytest, hypothesis, Pinocchio, Playwright, ...)
install-dev: $(VENV)/.installed-dev

$(VENV)/.installed-dev: $(VENV)/.installed
	$(PIP) install -q -e '.[dev]'
	touch $@

# the main job: design the tendons, simulate the three configurations, compare them; the
# independent steps run side by side (one per core), their output printed in order. SEA-only is
# simulated beside the two designs: on a fresh install it compiles the model meanwhile, and
# mono and bi then load it instead of compiling it too
DEMO := runs/demo-$(shell date -u +%Y%m%dT%H%M%S)
RUN_DIR = $(PY) -c "import json, sys; print(json.load(sys.stdin)['run_dir'])"
demo: install
	@mkdir -p $(DEMO)
	@set -e; \
	$(ELEG) optimize --config mono --out $(DEMO) > $(DEMO)/.optimize-mono.log & a=$$!; \
	$(ELEG) optimize --config bi --out $(DEMO) > $(DEMO)/.optimize-bi.log & b=$$!; \
	$(ELEG) simulate --config sea --out $(DEMO) --json > $(DEMO)/.sea.json & s=$$!; \
	wait $$a; wait $$b; wait $$s; cat $(DEMO)/.optimize-mono.log $(DEMO)/.optimize-bi.log
	@set -e; \
	for c in mono bi; do $(ELEG) simulate --config $$c --out $(DEMO) --json > $(DEMO)/.$$c.json & \
	  eval "p_$$c=$$!"; done; \
	wait $$p_mono; wait $$p_bi; \
	for c in sea mono bi; do $(RUN_DIR) < $(DEMO)/.$$c.json; done > $(DEMO).runs
	$(ELEG) analyze $$(cat $(DEMO).runs)
	$(ELEG) report $$(cat $(DEMO).runs) $(DEMO)/*_optimize --out $(DEMO)/report
	@rm -f $(DEMO).runs $(DEMO)/.*.log $(DEMO)/.*.json
	@echo "report: $(DEMO)/report/report.html"

test: install-dev
	$(PY) -m pytest

test-slow: install-dev
	$(PY) -m pytest -m slow

lint: install-dev
	$(VENV)/bin/ruff check eleg_cli tests benchmarks
	$(VENV)/bin/ruff format --check eleg_cli tests benchmarks
	$(VENV)/bin/lint-imports

# the documentation site into site/; a warning (a broken link, a missing anchor) fails it
docs: install
	$(PIP) install -q -e '.[docs]'
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict --quiet
	@echo "docs: site/index.html"

bench: install-dev
	$(PIP) install -q -e '.[dev,bench]'
	$(PY) benchmarks/bench_simulate.py
	$(PY) benchmarks/bench_sweep.py
	$(PY) benchmarks/bench_identify.py

# real time at 1 kHz, eleg beside its floor: a bare pty exchange and the serial bridge; raw
# sockets, python-can and CAN over udp_multicast (as root: a network namespace)
bench-realtime: install
	$(PY) benchmarks/bench_realtime.py $(or $(SECONDS),10) eleg-serial
	$(PY) benchmarks/bench_realtime.py $(or $(SECONDS),10) eleg-udp

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
