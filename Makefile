# uavnav: two commands for a newcomer.
#   make demo   set up .venv and run the main job on shipped defaults
#   make test   set up .venv and run the linter and the test suite
VENV ?= .venv
PY := $(VENV)/bin/python
PIP := $(VENV)/bin/pip
STAMP := $(VENV)/.installed-stamp

.PHONY: setup demo test lint bench clean

$(STAMP): pyproject.toml
	python3 -m venv $(VENV)
	$(PIP) install -q --upgrade pip
	# torch first, pinned: a CPU build on local disk (a looser requirement pulls a multi-GB CUDA build)
	$(PIP) install -q torch==2.13.0
	$(PIP) install -q -e ".[test,ray,tensorboard,peers,deploy,swarm]"
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/uavnav demo

test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/pytest

lint: $(STAMP)
	$(VENV)/bin/ruff check .

bench: $(STAMP)
	$(VENV)/bin/uavnav bench env --num-envs 256 --steps 200 --json

clean:
	rm -rf $(VENV) build *.egg-info demo.gif
