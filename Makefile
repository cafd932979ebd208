# Two commands on a fresh clone: `make demo` and `make test`. Both create .venv if missing.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint install clean

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet -c constraints.txt -e ".[dev]"
	touch $(STAMP)

install: $(STAMP)

# The main job: a quickstart ReplayIRL training in local Ray mode (evaluation and a report come later).
demo: $(STAMP)
	$(BIN)/distributed-irl data prepare
	$(BIN)/distributed-irl data demos --scene students001
	$(BIN)/distributed-irl train --config configs/quickstart.yaml --mode local train.name=quickstart-$$(date +%Y%m%d-%H%M%S)

lint: $(STAMP)
	$(BIN)/ruff check distributed_irl tests
	$(BIN)/ruff format --check distributed_irl tests
	$(BIN)/mypy

test: lint
	$(BIN)/python -m pytest -m "not gpu"

clean:
	rm -rf $(VENV) data/cache runs .pytest_cache
