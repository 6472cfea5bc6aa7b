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

setup: $(VENV)/.installed $(VENV)/.llvm-checked $(VENV)/.kernels-compiled $(VENV)/.browser-checked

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

# The results page's browser test (tests/test_html_report.py::test07) drives Debian's Chromium
# through Playwright (a Python dependency; no `playwright install`). Installed with apt-get when
# missing and we are root; the stamp is written only once the browser exists.
CHROMIUM := /usr/bin/chromium
$(VENV)/.browser-checked: $(VENV)/.installed
	@if [ -x $(CHROMIUM) ]; then touch $@; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	  echo "[setup] installing Debian's chromium (the results page's browser test)"; \
	  export DEBIAN_FRONTEND=noninteractive; \
	  { apt-get install -y -q chromium >/dev/null || { apt-get update -q >/dev/null && apt-get install -y -q chromium >/dev/null; }; } \
	    && [ -x $(CHROMIUM) ] && touch $@ || echo "[setup] chromium could not be installed: the browser test will skip"; \
	else echo "[setup] no $(CHROMIUM) and not root with apt-get: the browser test will skip"; fi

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
