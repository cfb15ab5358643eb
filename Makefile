# Two entry points: `make bench` (main job) and `make test`. Both build .venv on a fresh machine.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: bench test install clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip

# torch first, from its exact pin (a local CPU wheel here), then everything else under the same constraints.
$(STAMP): $(BIN)/python pyproject.toml constraints.txt
	$(BIN)/pip install -c constraints.txt torch==2.13.0
	$(BIN)/pip install -c constraints.txt -e ".[test,rl,bench,datasets,bc,distributed,mujoco]"
	touch $(STAMP)

install: $(STAMP)

bench: $(STAMP)
	$(BIN)/tirl bench --preset quick

test: $(STAMP)
	$(BIN)/python -m pytest -q

clean:
	rm -rf $(VENV)
