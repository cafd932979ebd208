# Two commands on a fresh clone: `make demo` and `make test`. Both create .venv if missing.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint install image clean

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet -c constraints.txt -e ".[dev,deploy]"
	touch $(STAMP)

install: $(STAMP)

# The main job: a quickstart ReplayIRL training in local Ray mode on students001, evaluation on every
# pedestrian of students003 and zara, and the report (about 5 minutes on 2 cores after the install).
DEMO := quickstart-$(shell date +%Y%m%d-%H%M%S)
demo: $(STAMP)
	$(BIN)/distributed-irl data prepare
	$(BIN)/distributed-irl data demos --scene students001
	$(BIN)/distributed-irl train --config configs/quickstart.yaml --mode local train.name=$(DEMO)
	$(BIN)/distributed-irl evaluate --run runs/$(DEMO) --scenes students003 zara
	$(BIN)/distributed-irl report --runs runs/$(DEMO) --out reports/$(DEMO) --command "make demo"

lint: $(STAMP)
	$(BIN)/ruff check distributed_irl tests
	$(BIN)/ruff format --check distributed_irl tests
	$(BIN)/mypy
	$(BIN)/lint-imports

# Two xdist workers; the Ray tests in two groups, each in order on one worker (tests/conftest.py).
test: lint
	$(BIN)/python -m pytest -m "not gpu" -n 2 --dist loadgroup --durations=20

# The image a Ray cluster runs (cluster/Dockerfile, cluster/README.md): Ray's image with the package's wheel.
# Push it where the cluster pulls from: docker push $(IMAGE). For GPU nodes, Ray's GPU image and a CUDA torch:
# make image IMAGE=...:0.1.0-gpu RAY_IMAGE=rayproject/ray:2.61.0-py311-gpu TORCH_INDEX=https://download.pytorch.org/whl/cu128
IMAGE ?= ghcr.io/your-org/distributed-irl:0.1.0
RAY_IMAGE ?= rayproject/ray:2.61.0-py311
TORCH_INDEX ?= https://download.pytorch.org/whl/cpu
image:
	docker build -f cluster/Dockerfile --build-arg RAY_IMAGE=$(RAY_IMAGE) --build-arg TORCH_INDEX=$(TORCH_INDEX) -t $(IMAGE) .

clean:
	rm -rf $(VENV) data/cache runs reports reproduce .pytest_cache build dist
