# Two commands do all set-up on a fresh machine:
#   make bench   -> venv + install + LLVM check, then the default (quick) benchmark sweep into results/
#   make test    -> the same set-up, then the test suite
# Both are idempotent: finished set-up steps leave a stamp in .venv/ and are skipped.

PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
PROFILE ?= quick
PYTEST_ARGS ?=

.PHONY: bench test setup llvm clean-cache

setup: $(VENV)/.installed $(VENV)/.llvm-checked $(VENV)/.kernels-compiled

$(VENV)/bin/python:
	@echo "[setup] creating virtual environment $(VENV)"
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip

$(VENV)/.installed: $(VENV)/bin/python pyproject.toml
	@echo "[setup] installing the package and its dependencies (editable)"
	$(PY) -m pip install --quiet -e .
	@touch $@

# Mitsuba's LLVM variants need a libLLVM >= 16: harness.mitsuba_backend probes each one in a
# subprocess (a real render, so an old LLVM cannot abort us), installs Debian's libllvm19 when root,
# and otherwise falls back to the scalar variants. The stamp is written only when LLVM works, so a
# fallback is retried on the next run. The harness makes the same decision when called directly.
$(VENV)/.llvm-checked: $(VENV)/.installed
	@$(PY) -m harness.cli backend --prefix "[setup] " && touch $@ || echo "[setup] (the LLVM check runs again next time)"

llvm: $(VENV)/.llvm-checked

# Compile every numba kernel once (minutes on a cold cache; numba keeps the machine code under
# __pycache__/numba-<hash>/, the hash of every kernel module, transport/jit.py), so test and sweep
# worker processes load it instead of each compiling it. Any kernel module's edit changes the hash
# and so recompiles everything; the stamp only skips this warm-up.
KERNEL_SOURCES := $(shell find transport estimators baselines -name "*.py")
$(VENV)/.kernels-compiled: $(VENV)/.installed $(KERNEL_SOURCES)
	@echo "[setup] compiling the numba kernels (cached after the first time)"
	$(PY) -m harness.cli compile --quiet
	@touch $@

bench: setup
	@echo "[bench] running the '$(PROFILE)' benchmark sweep into results/"
	$(PY) -m harness.cli bench --profile $(PROFILE)

test: setup
	@echo "[test] running the test suite"
	$(PY) -m pytest $(PYTEST_ARGS)

clean-cache:
	rm -rf cache/
