# ocrl developer entry points. `make run` (the main job) and `make test` are the README's two commands;
# both create and fill the virtual environment themselves on a fresh machine.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp

.PHONY: venv test lint run demo bench clean

venv: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	# torch first and pinned: an unpinned torch would pull a multi-GB CUDA build.
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -c constraints.txt -e '.[dev,dask]'
	touch $(STAMP)

# One pytest worker per CPU (pytest-xdist); TEST_WORKERS=0 runs the suite in this process.
TEST_WORKERS ?= auto

test: venv
	$(PY) -m pytest -q -n $(TEST_WORKERS)

lint: venv
	$(PY) -m ruff check .

# The main job: the quick profile of the break-even regret study (Ch. 3; ~13 min on 2 cores, RL training most of it).
# Writes results/regret/{cells.csv,summary.json,regret.png,trajectories.png,report.md}; running it
# again resumes (finished cells are kept).
run: venv
	$(VENV)/bin/ocrl regret --profile quick --out results/regret

# The single pieces: the models' twin check, the swing-up OC, RTI NMPC closed loops (results/*.png).
demo: venv
	$(VENV)/bin/ocrl models check
	$(VENV)/bin/ocrl ocp swingup --plot results/swingup_oc.png
	$(VENV)/bin/ocrl nmpc swingup --controller rti --plot results/swingup_rti_mu0.png
	$(VENV)/bin/ocrl nmpc swingup --controller rti --mu 0.1 --plot results/swingup_rti_mu0.1_frozen.png

bench: venv
	$(PY) -m ocrl.benchmarks.perf_models

clean:
	rm -rf $(VENV) .pytest_cache build *.egg-info
