# Two commands do all the set-up on a fresh machine:
#   make demo   create .venv, install drumpiv, analyse the bundled sample video
#   make test   create .venv, install drumpiv with its test tools, run the test suite
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
TESTSTAMP := $(VENV)/.installed-test

.PHONY: demo test test-slow bench lint clean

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
	$(BIN)/python -m pytest -m "not slow" -q

test-slow: $(TESTSTAMP)
	$(BIN)/python -m pytest -m slow -q

bench: $(TESTSTAMP)
	$(BIN)/python bench/bench_analyze.py --quick
	$(BIN)/python bench/bench_piv.py --pairs 6
	$(BIN)/python bench/bench_surface.py --seconds 3
	$(BIN)/python bench/bench_dem.py --full-revolution

lint: $(TESTSTAMP)
	$(BIN)/ruff check .

clean:
	rm -rf $(VENV) demo_out sample_data/demo.drumpiv .pytest_cache
