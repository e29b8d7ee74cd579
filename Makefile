# ocrl developer entry points. `make run` (the main job) and `make test` are the README's two commands;
# both create and fill the virtual environment themselves on a fresh machine.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
# The package as a wheel installs it (ocrl/<folder> for each top-level folder), as symbolic links:
# import-linter and the API reference read packages from one directory tree.
PKG := build/pkg
LAYERS := models ocp estimation learning benchmarks

.PHONY: venv test test-fast lint docs pkg run demo bench clean

venv: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	# torch first and pinned: an unpinned torch would pull a multi-GB CUDA build.
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -c constraints.txt -e '.[dev,dask,docs]'
	touch $(STAMP)

# The RL layer's SBX backend (JAX, ~600 MB) is an extra of its own: the quick regret study trains
# with it (`make run`) and the tests exercise it; a plain install (`make venv`) leaves it out.
SBX_STAMP := $(VENV)/.sbx-stamp

$(SBX_STAMP): $(STAMP)
	$(PY) -m pip install --quiet -c constraints.txt -e '.[sbx]'
	touch $(SBX_STAMP)

# One pytest worker per CPU (pytest-xdist); TEST_WORKERS=0 runs the suite in this process.
TEST_WORKERS ?= auto

test: venv $(SBX_STAMP)
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadgroup

# The fast tier for the edit loop: everything not marked slow (CI runs `make test`, all of it).
test-fast: venv $(SBX_STAMP)
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadgroup -m "not slow"

pkg:
	rm -rf $(PKG) && mkdir -p $(PKG)/ocrl
	cp ocrl/*.py $(PKG)/ocrl/
	for d in $(LAYERS); do ln -s ../../../$$d $(PKG)/ocrl/$$d; done

# ruff (style, bare top-level imports banned) and the import-linter layers contract (pyproject.toml).
lint: venv pkg
	$(PY) -m ruff check .
	cd $(PKG) && PYTHONPATH=. $(abspath $(VENV))/bin/lint-imports --no-cache --config $(abspath pyproject.toml)

# The documentation site (MkDocs, API reference from the numpydoc docstrings) in build/site.
docs: venv pkg
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict --quiet

# The main job: the quick profile of the break-even regret study (Ch. 3; ~5 min on 2 cores, RL training most of it).
# Writes results/regret/{cells.csv,summary.json,regret.png,trajectories.png,report.md}; running it
# again resumes (finished cells are kept).
run: venv $(SBX_STAMP)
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
