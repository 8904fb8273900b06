# crowdskill: `make demo` runs the main job, `make test` the test suite; both set up .venv.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test install bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip

$(STAMP): pyproject.toml requirements-agents.txt | $(BIN)/python
	$(BIN)/pip install --quiet -e ".[bench,test]" -r requirements-agents.txt
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/crowdskill demo

test: $(STAMP)
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	PYTHON=$(BIN)/python benchmarks/regenerate.sh crowdskill-data/fast --fast
	$(BIN)/python benchmarks/summary.py --compare crowdskill-data/fast

clean:
	rm -rf $(VENV) crowdskill-data
