# Two entry points that work on a fresh machine: `make demo` (the main job) and `make test`.
# Both create .venv and install the project into it on first use.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-hasten

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

.PHONY: demo sim test lint bench venv
venv: $(STAMP)

demo: $(STAMP)
	MUJOCO_GL=egl $(BIN)/hasten demo

sim: $(STAMP)
	MUJOCO_GL=egl $(BIN)/hasten sim --task flat-erase --speed 10 --render runs/sim-flat-erase-10x.png

# Two workers, the wall-clock tests one after another on one of them; then the tests that must run
# with nothing beside them (tests/conftest.py).
TEST_WORKERS ?= 2
test: $(STAMP)
	$(BIN)/ruff check .
	MUJOCO_GL=egl $(BIN)/pytest -q -n $(TEST_WORKERS) --dist loadgroup --durations=15 -m "not alone"
	MUJOCO_GL=egl $(BIN)/pytest -q -m alone

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

bench: $(STAMP)
	MUJOCO_GL=egl $(BIN)/hasten bench sim
	MUJOCO_GL=egl $(BIN)/hasten bench zenoh
