# uavnav: `make run` reproduces the paper's experiment (quick preset), `make test` runs the tests.
PYTHON ?= python3.11
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: install run test lint clean

install: $(STAMP)

# torch is installed first, pinned, so that pip takes the CPU build on disk instead of
# fetching a multi-GB CUDA build; the project itself only asks for torch>=2.3.
$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -e ".[dev]"
	touch $(STAMP)

# the quick reproduction: our 4 agents at their tuned configs x 3 seeds, about 9 minutes on
# 2 cores; rerunning continues where it stopped
run: $(STAMP)
	$(VENV)/bin/uavnav reproduce --preset quick --out results/quick
	@echo "Report: results/quick/report.md (figures in results/quick/figures/)"

# PYTEST_ARGS: extra pytest options, e.g. PYTEST_ARGS=--random-order (what CI runs);
# TEST_WORKERS: pytest-xdist processes (one per core of these 2-core machines; 0: in-process)
TEST_WORKERS ?= 2
test: $(STAMP)
	$(PY) -m pytest -n $(TEST_WORKERS) $(PYTEST_ARGS)

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests bench tools examples
	$(VENV)/bin/ruff format --check src tests bench tools examples

clean:
	rm -rf $(VENV) results .pytest_cache
