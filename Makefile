# Two commands on a fresh clone: `make demo` and `make test`. Both create .venv if missing.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint install clean

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -c constraints.txt -e ".[dev]"
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/distributed-irl data prepare
	$(BIN)/distributed-irl data demos --scene students001
	$(BIN)/distributed-irl bench env

lint: $(STAMP)
	$(BIN)/ruff check distributed_irl tests scripts

test: lint
	$(BIN)/python -m pytest -m "not gpu"

clean:
	rm -rf $(VENV) data/cache runs .pytest_cache
