# ocrl developer entry points. `make run` (the main job) and `make test` are the README's two commands;
# both create and fill the virtual environment themselves on a fresh machine.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp

.PHONY: venv test lint run bench clean

venv: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	# torch first and pinned: an unpinned torch would pull a multi-GB CUDA build.
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -c constraints.txt -e '.[dev,dask]'
	touch $(STAMP)

test: venv
	$(PY) -m pytest -q

lint: venv
	$(PY) -m ruff check .

# The main job. Until the regret suite lands (issue: break-even study) it checks every model's
# CasADi twin against Pinocchio and prints the result as JSON.
run: venv
	$(VENV)/bin/ocrl --help
	$(VENV)/bin/ocrl models check

bench: venv
	$(PY) -m benchmarks.perf_models

clean:
	rm -rf $(VENV) .pytest_cache build *.egg-info
