# Two commands do all the set-up on a fresh machine:
#   make demo   create .venv, install drumpiv, analyse the bundled sample video
#   make test   create .venv, install drumpiv with its test tools, run the test suite
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
TESTSTAMP := $(VENV)/.installed-test

.PHONY: demo test test-slow test-portability bench lint clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

# the demo needs drumpiv alone; the tests add their tools and dask (the executor tests)
$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e .
	touch $(STAMP)

$(TESTSTAMP): pyproject.toml $(STAMP)
	$(BIN)/python -m pip install --quiet -e '.[dev,dask]'
	touch $(TESTSTAMP)

demo: $(STAMP)
	$(BIN)/drumpiv analyze sample_data/demo.mp4
	@echo "Results in sample_data/demo.drumpiv/ (profile.csv, fit.json, figures/)"

test: $(TESTSTAMP)
	$(BIN)/python -m pytest -m "not slow" -q -p no:randomly

# The suite must pass on any CPU, terminal, path, order and number of cores (issue #22): in
# file order and shuffled (pytest-randomly), at 40 and 300 columns, with the pipeline tests on
# 1 and 2 workers, and with numpy's SIMD dispatch cut to the AVX2 level and to the baseline
# (the names numpy 2.x accepts: `python -c "import numpy; numpy.show_runtime()"`). ~9 min
# each on 2 cores: run it on an idle machine.
NPY_AVX512 := X86_V4 AVX512_ICL AVX512_SPR
PORTABLE := $(BIN)/python -m pytest -m "not slow" -q -p no:cacheprovider
test-portability: $(TESTSTAMP)
	$(PORTABLE) -p no:randomly
	$(PORTABLE) -p randomly
	COLUMNS=40 $(PORTABLE) -p no:randomly
	COLUMNS=300 $(PORTABLE) -p no:randomly
	DRUMPIV_TEST_JOBS=2 $(PORTABLE) -p no:randomly
	NPY_DISABLE_CPU_FEATURES="$(NPY_AVX512)" $(PORTABLE) -p no:randomly
	NPY_DISABLE_CPU_FEATURES="X86_V3 $(NPY_AVX512)" $(PORTABLE) -p no:randomly

test-slow: $(TESTSTAMP)
	$(BIN)/python -m pytest -m slow -q -p no:randomly

bench: $(TESTSTAMP)
	$(BIN)/python bench/bench_analyze.py --quick
	$(BIN)/python bench/bench_piv.py --pairs 6
	$(BIN)/python bench/bench_surface.py --seconds 3
	$(BIN)/python bench/bench_dem.py --full-revolution

lint: $(TESTSTAMP)
	$(BIN)/ruff check .

clean:
	rm -rf $(VENV) demo_out sample_data/demo.drumpiv .pytest_cache
