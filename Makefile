# Two entry points: `make bench` (main job) and `make test`. Both build .venv on a fresh machine.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
BENCH_STAMP := $(VENV)/.installed-bench
TEST_STAMP := $(VENV)/.installed-all

.PHONY: bench test lint format install clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip

# torch first, from its exact pin, then the project under the same constraints.
$(BENCH_STAMP): $(BIN)/python pyproject.toml constraints.txt
	$(BIN)/pip install -c constraints.txt torch==2.13.0
	$(BIN)/pip install -c constraints.txt -e ".[bench,bc,primitives]"
	touch $(BENCH_STAMP)

# everything: every extra (RL, Minari, Ray, MuJoCo, torchrl) and the test tools, so CI tests them all
$(TEST_STAMP): $(BENCH_STAMP)
	$(BIN)/pip install -c constraints.txt -e ".[all,test]"
	touch $(TEST_STAMP)

install: $(TEST_STAMP)

# the quick preset: Table I for the five costs (plain and goal-exact), BC, the movement primitives and the naive
# floor on both envs
bench: $(BENCH_STAMP)
	$(BIN)/tirl bench --preset quick

test: $(TEST_STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/python -m pytest -q -n 2 --dist loadgroup

lint: $(TEST_STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: $(TEST_STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

clean:
	rm -rf $(VENV)
