# Two commands do all of the set-up themselves on a fresh machine with Python 3.11:
#   make demo   - create .venv, install, run the main job (the quick benchmark, < 10 min)
#   make test   - create .venv, install, run the test suite
PYTHON ?= python3.11
VENV ?= .venv
BIN := $(VENV)/bin
OUT ?= results/demo

.PHONY: demo test install clean

$(BIN)/biped-bench: pyproject.toml
	@command -v $(PYTHON) >/dev/null || { echo "need $(PYTHON) on PATH (or: make PYTHON=python3 ...)"; exit 1; }
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	# CPU build of torch first: a plain 'torch' requirement would pull a multi-GB CUDA build.
	$(BIN)/pip install -q torch==2.13.0 || $(BIN)/pip install -q torch --index-url https://download.pytorch.org/whl/cpu
	$(BIN)/pip install -q -e '.[test,ray,sbx]'
	touch $@

install: $(BIN)/biped-bench

demo: install
	$(BIN)/biped-bench check --out $(OUT)/check --overwrite
	$(BIN)/biped-bench bench --quick --out $(OUT)

test: install
	$(BIN)/python -m pytest -q

clean:
	rm -rf $(VENV) build *.egg-info
