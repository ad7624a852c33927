# Two entry points: `make test` and `make paper`. Each bootstraps .venv on its own.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp

.PHONY: test test-all paper bench lint clean

$(PY):
	$(PYTHON) -m venv $(VENV)

# Re-install only when pyproject.toml changes.
$(STAMP): pyproject.toml | $(PY)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e ".[test,fast,coast]"
	touch $(STAMP)

test: $(STAMP)
	$(PY) -m ruff check adjointdoc tests benchmarks paper_figures studies
	$(PY) -m pytest -q -m "not slow"

test-all: $(STAMP)
	$(PY) -m pytest -q

paper: $(STAMP)
	$(VENV)/bin/adjointdoc paper --out paper_output

bench: $(STAMP)
	$(PY) benchmarks/run.py

clean:
	rm -rf $(VENV) paper_output
