# Two commands do all the set-up: `make demo` (the main job) and `make test` (the tests).
# Both create or reuse a virtual environment in $(VENV) and install bevstack into it.
PYTHON ?= python3
VENV ?= .venv
# The CPU build by default (a bare `torch` can pull a multi-GB CUDA build). Override with
# `make test TORCH='torch==2.4.1'`; an already installed torch in the venv is kept.
TORCH ?= torch==2.13.0
PY := $(VENV)/bin/python
STAMP := $(VENV)/.bevstack-installed

.PHONY: setup demo test clean-venv

$(STAMP): setup.cfg pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	@$(PY) -c "import torch" 2>/dev/null || $(PY) -m pip install -q "$(TORCH)"
	$(PY) -m pip install -q -e ".[tests,deploy]"
	@touch $(STAMP)

setup: $(STAMP)

test: $(STAMP)
	OMP_NUM_THREADS=$${OMP_NUM_THREADS:-2} $(PY) -m pytest -q tests

demo: $(STAMP)
	$(PY) tools/demo.py

clean-venv:
	rm -rf $(VENV)
