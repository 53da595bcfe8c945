# Two commands do all of the set-up themselves on a fresh machine with Python 3.11:
#   make demo   - create .venv, install, run the main job (the quick benchmark, 7-13 min after the install)
#   make test   - create .venv, install, run the test suite
# Both install the exact versions of requirements.lock (the ones results/ was made with).
#   make lock   - regenerate requirements.lock in a fresh venv (see the target below)
PYTHON ?= python3.11
VENV ?= .venv
BIN := $(VENV)/bin
OUT ?= out/demo
LOCK ?= requirements.lock
EXTRAS := test,ray,sbx,tensorboard,recordvideo,drake
# CPU builds of torch, for where the lock's torch (a +cpu build) is not on PyPI or a local wheel.
TORCH_CPU_INDEX ?= https://download.pytorch.org/whl/cpu

.PHONY: demo test install lock clean

$(BIN)/biped-bench: pyproject.toml $(LOCK)
	@command -v $(PYTHON) >/dev/null || { echo "need $(PYTHON) on PATH (or: make PYTHON=python3 ...)"; exit 1; }
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	# CPU build of torch first (the lock's torch==...+cpu): a plain 'torch' requirement would pull a
	# multi-GB CUDA build. A local wheel or PyPI if either has it, else PyTorch's CPU index.
	$(BIN)/pip install -q -c $(LOCK) torch || $(BIN)/pip install -q -c $(LOCK) torch --extra-index-url $(TORCH_CPU_INDEX)
	$(BIN)/pip install -q -c $(LOCK) -e '.[$(EXTRAS)]'
	touch $@

install: $(BIN)/biped-bench

demo: install
	@echo "make demo: biped-bench check, then the quick benchmark (biped-bench bench --quick) into $(OUT);"
	@echo "  7-13 minutes on an idle 2-core machine after the install (measured: 7 min 24 s on one CPU, 12 min 38 s on a slower one)."
	$(BIN)/biped-bench check --out $(OUT)/check --overwrite
	$(BIN)/biped-bench bench --quick --out $(OUT)
	@echo "make demo: done. The report: $(OUT)/report.md and $(OUT)/report.html (the check: $(OUT)/check)."
	@echo "  The full benchmark (the paper's DDPG on JAX, 10 seeds per engine, about 2 hours on 2 cores):"
	@echo "  $(BIN)/biped-bench bench --full --preset paper-jax --seeds 0-9 --workers 2 --out out/bench-full"

# Two workers (pytest-xdist): the suite is CPU-bound, and this machine has two cores.
TEST_WORKERS ?= 2
test: install
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS)

# make lock                    - re-resolve '.[test,ray,sbx]' in a fresh venv, every package held to
#                                its version in requirements.lock: rewrites the same file unless
#                                pyproject.toml gained or lost a dependency (those are resolved anew)
# make lock UPGRADE="scipy"    - the same, but the named packages (space-separated) move to the newest
#                                release pyproject.toml allows; UPGRADE=all re-resolves everything.
#                                Moving an engine or a learner (mujoco mujoco-core mujoco-studio
#                                mujoco-studio-wasm, pybullet, dartpy, torch, numpy, gymnasium,
#                                stable-baselines3, jax jaxlib flax sbx-rl) changes results:
#                                committed results/ record the versions they were made with.
# The lock is for CPython 3.11 on x86_64 Linux (pip freeze records no platform markers).
LOCK_VENV ?= /tmp/biped-bench-lock-venv
UPGRADE ?=
lock:
	@command -v $(PYTHON) >/dev/null || { echo "need $(PYTHON) on PATH (or: make PYTHON=python3 ...)"; exit 1; }
	rm -rf $(LOCK_VENV)
	$(PYTHON) -m venv $(LOCK_VENV)
	$(LOCK_VENV)/bin/pip install -q --upgrade pip
	touch $(LOCK_VENV)/keep.txt
	# What stays: every pin of the current lock but those named in UPGRADE (names compared as pip does).
	test ! -f $(LOCK) || awk -v up="$(UPGRADE)" ' \
	  BEGIN { n = split(tolower(up), a, " "); for (i = 1; i <= n; i++) { gsub(/[-_.]+/, "-", a[i]); drop[a[i]] = 1 } } \
	  /^[A-Za-z0-9]/ { name = tolower($$0); sub(/[=<>!~ ;\[].*/, "", name); gsub(/[-_.]+/, "-", name); \
	                   if (!(name in drop) && !("all" in drop)) print }' $(LOCK) > $(LOCK_VENV)/keep.txt
	$(LOCK_VENV)/bin/pip install -q -c $(LOCK_VENV)/keep.txt torch \
	  || $(LOCK_VENV)/bin/pip install -q -c $(LOCK_VENV)/keep.txt torch --extra-index-url $(TORCH_CPU_INDEX)
	$(LOCK_VENV)/bin/pip install -q -c $(LOCK_VENV)/keep.txt -e '.[$(EXTRAS)]'
	$(LOCK_VENV)/bin/pip check
	{ echo "# requirements.lock: every package of pip install -e '.[$(EXTRAS)]', pinned (pip constraints format)."; \
	  echo "# make install / make test / make demo install from it:"; \
	  echo "#   pip install -c requirements.lock torch; pip install -c requirements.lock -e '.[$(EXTRAS)]'"; \
	  echo "# Made by 'make lock' (Makefile): a fresh venv, the project installed with the previous lock as"; \
	  echo "# constraints, then pip freeze. Python $$($(LOCK_VENV)/bin/python -c 'import platform; print(platform.python_version(), platform.system(), platform.machine())'): the lock is for CPython 3.11, x86_64 Linux."; \
	  echo "# Refresh: make lock UPGRADE=\"pkg ...\" (or UPGRADE=all); an engine's or a learner's new version"; \
	  echo "# changes results, and results/**/config.json record the versions each run was made with."; \
	  $(LOCK_VENV)/bin/pip freeze --exclude-editable; } > $(LOCK).new
	mv $(LOCK).new $(LOCK)
	rm -rf $(LOCK_VENV)
	git diff --stat -- $(LOCK) 2>/dev/null || true

clean:
	rm -rf $(VENV) build *.egg-info
