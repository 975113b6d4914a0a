# powerctl: two commands for a newcomer, `make demo` and `make test`; each installs what it needs.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo test lint typecheck bench report compile clean-compiled clean python-can-stress

# pip prints what it collects and installs (and download bars on a terminal).
$(STAMP): pyproject.toml
	@echo "==> creating $(VENV) and installing powerctl with its test tools (pip)"
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --progress-bar on -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	@echo "==> compiling the controller's hot path with mypyc (skipped without a C compiler)"
	$(PY) tools/compile_hot_path.py --if-possible
	@echo "==> running the closed-loop ET-17 endurance (plant simulator + controller)"
	$(PY) -m sim_harness.sim.demo

# The suite runs twice: on the mypyc-compiled hot path (what `make compile` ships; skipped, with
# a message, where there is no C compiler) and on the same modules' Python source.
test: $(STAMP)
	$(PY) tools/compile_hot_path.py --if-possible
	$(PY) -m pytest -q $(PYTEST_ARGS)
	POWERCTL_PURE_PYTHON=1 $(PY) -m pytest -q $(PYTEST_ARGS)

# python-can's own back-to-back bus tests against the zenoh interface, 50 times in a row (its
# source distribution is fetched once into .cache/python-can/). `make test` runs them 5 times.
python-can-stress: $(STAMP)
	$(PY) -m tests.python_can_suite --only back2back --repeat 50

# The per-tick modules (controller/_compiled.py: HOT_PATH_MODULES) compiled in place by mypyc.
compile: $(STAMP)
	$(PY) tools/compile_hot_path.py

clean-compiled:
	$(PYTHON) tools/compile_hot_path.py --clean

lint: $(STAMP)
	$(VENV)/bin/ruff check controller sim_harness tests tools
	$(VENV)/bin/mypy
	$(VENV)/bin/mypy tools
	$(VENV)/bin/mypy --explicit-package-bases tests

bench: compile .venv-bench/.installed .venv-car/.installed
	$(VENV)/bin/powerctl bench --json bench.json --car-python .venv-car/bin/python

# The validation reports, rerun from the data (docs/reports/SECTION.md + figures); the hot path
# compiled as for the bench (skipped without a C compiler), PyBaMM from .venv-bench for the ECM
# comparison. REPORT_ARGS="--only battery limits" runs some sections.
report: $(STAMP) .venv-bench/.installed .venv-car/.installed
	$(PY) tools/compile_hot_path.py --if-possible
	@start=$$(date +%s); $(VENV)/bin/powerctl report --out docs/reports \
	  --car-python .venv-car/bin/python $(REPORT_ARGS); \
	rc=$$?; echo "==> make report: $$(( $$(date +%s) - start )) s"; exit $$rc

# The car's install (core dependencies only, as `pip install .` on the car): the start-up figures
# of the bench and the report are measured in it.
.venv-car/.installed: pyproject.toml
	$(PYTHON) -m venv .venv-car
	.venv-car/bin/pip install --quiet -e .
	touch $@

# PyBaMM only in the benchmark environment (the ECM cross-check), never in .venv.
.venv-bench/.installed: pyproject.toml
	$(PYTHON) -m venv .venv-bench
	.venv-bench/bin/pip install --quiet -e . pybamm
	touch $@

clean: clean-compiled
	rm -rf $(VENV) build *.egg-info .pytest_cache .mypy_cache .ruff_cache
