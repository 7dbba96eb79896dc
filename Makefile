# `make demo` and `make test` each create .venv when it is missing, with the first Python >= 3.11
# found (systemd/find-python.sh; `make PYTHON=/path/to/python3.X` picks one).
PYTHON ?=
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || { python=$$($(SHELL) systemd/find-python.sh $(PYTHON)) && $$python -m venv $(VENV); }
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/sspql sim --episodes 5 --seed 0 --out runs/demo

lint: $(STAMP)
	$(BIN)/ruff check interfaces runtime controller drivers sim bench sspql tests
	$(BIN)/mypy

test: lint
	$(BIN)/python -m pytest -q

clean:
	rm -rf $(VENV) runs .pytest_cache .mypy_cache .ruff_cache
