# Two entry points for a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
PIP := $(VENV)/bin/pip

.PHONY: demo test lint bench clean

$(VENV)/.torch:
	$(PYTHON) -m venv $(VENV)
	$(PIP) install --upgrade pip
	# The pinned CPU wheel first: an open torch range pulls a multi-GB CUDA build.
	$(PIP) install torch==2.13.0
	touch $@

$(VENV)/.demo: $(VENV)/.torch pyproject.toml
	$(PIP) install -e .
	touch $@

$(VENV)/.dev: $(VENV)/.torch pyproject.toml
	$(PIP) install -e ".[dev]"
	touch $@ $(VENV)/.demo

demo: $(VENV)/.demo
	$(VENV)/bin/crwm demo

test: $(VENV)/.dev
	$(VENV)/bin/ruff check crwm tests bench
	$(VENV)/bin/mypy crwm/errors.py crwm/pool.py crwm/normalize.py crwm/task.py crwm/dataset.py crwm/artifact.py crwm/graph.py crwm/export.py crwm/prompts crwm/tools
	$(PY) -m pytest -q; rc=$$?; if [ $$rc -eq 5 ]; then echo 'pytest collected no tests' >&2; exit 1; fi; exit $$rc

bench: $(VENV)/.dev
	for b in bench/*.py; do [ "$$b" = bench/__init__.py ] || $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) build *.egg-info
