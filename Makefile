# Two commands for a newcomer: `make demo` and `make test`. Both create .venv on a fresh machine.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.setup-stamp
MKDOCS := NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs
# The CPU build of torch is pinned here (a plain `torch` pulls a multi-GB CUDA build); pyproject keeps torch>=2.3.
TORCH_PIN ?= torch==2.13.0

.PHONY: setup demo test docs lint format clean

$(STAMP): pyproject.toml Makefile
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q "$(TORCH_PIN)"
	# The torch pin as a constraint: rsl-rl-lib's torchvision would otherwise replace it (see pyproject).
	echo "$(TORCH_PIN)" > $(VENV)/constraints.txt
	$(PY) -m pip install -q -e ".[all,rsl-rl]" -c $(VENV)/constraints.txt
	touch $(STAMP)

setup: $(STAMP)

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
	rm -rf $(VENV) build dist site src/*.egg-info .pytest_cache .ruff_cache
