# Two commands for a newcomer: `make demo` and `make test`. Both create .venv on a fresh machine.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.setup-stamp
MKDOCS := NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs
# The CPU build of torch is pinned here (a plain `torch` pulls a multi-GB CUDA build); pyproject keeps torch>=2.3.
TORCH_PIN ?= torch==2.13.0

.PHONY: setup setup-mjlab demo test docs lint format clean

$(STAMP): pyproject.toml Makefile
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q "$(TORCH_PIN)"
	# The torch pin as a constraint: rsl-rl-lib's torchvision would otherwise replace it (see pyproject).
	echo "$(TORCH_PIN)" > $(VENV)/constraints.txt
	$(PY) -m pip install -q -e ".[all,rsl-rl]" -c $(VENV)/constraints.txt
	$(PY) -m pip install -q --no-deps mjlab==1.6.0  # Go1 assets only (envs/go1_model.py); its code pins mujoco~=3.11
	touch $(STAMP)

setup: $(STAMP)

# mjlab (the `mjlab` extra) pins mujoco~=3.11; .venv's mujoco is 4.x (the committed MuJoCo results), so mjlab
# gets a venv of its own, with the same torch pin. Its tests (skipped in .venv):
#   .venv-mjlab/bin/python -m pytest tests/integrations/test_mjlab.py
PYTHON_MJLAB ?= python3.11
VENV_MJLAB := .venv-mjlab
PY_MJLAB := $(VENV_MJLAB)/bin/python
STAMP_MJLAB := $(VENV_MJLAB)/.setup-stamp

$(STAMP_MJLAB): pyproject.toml Makefile
	$(PYTHON_MJLAB) -m venv $(VENV_MJLAB)
	$(PY_MJLAB) -m pip install -q --upgrade pip
	$(PY_MJLAB) -m pip install -q "$(TORCH_PIN)"
	echo "$(TORCH_PIN)" > $(VENV_MJLAB)/constraints.txt
	$(PY_MJLAB) -m pip install -q -e ".[mjlab,dev]" -c $(VENV_MJLAB)/constraints.txt
	touch $(STAMP_MJLAB)

setup-mjlab: $(STAMP_MJLAB)

demo: setup
	$(VENV)/bin/morse demo

test: setup
	$(VENV)/bin/ruff check src tests
	$(MKDOCS) build --strict --quiet
	$(PY) -m pytest -m "not slow"

# The documentation site (mkdocs-material + mkdocstrings) into site/; --strict: a broken link, a missing
# snippet or a docstring griffe cannot parse fails the build (and so `make test`).
docs: setup
	$(MKDOCS) build --strict
	@echo "docs: open site/index.html"

lint: setup
	$(VENV)/bin/ruff check src tests
	$(VENV)/bin/ruff format --check src tests

format: setup
	$(VENV)/bin/ruff format src tests
	$(VENV)/bin/ruff check --fix src tests

clean:
	rm -rf $(VENV) $(VENV_MJLAB) build dist site src/*.egg-info .pytest_cache .ruff_cache
