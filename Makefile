# Two commands (see README): `make demo` installs everything and registers bundled real data;
# `make test` installs everything and runs the whole test suite. Both work on a fresh Debian
# machine with Python 3.11 and are safe to re-run. CI (.ci/run) runs `make lint typecheck test`.
PYTHON ?= python3
VENV   ?= .venv
PY      = $(VENV)/bin/python
STAMP   = $(VENV)/.installed

.PHONY: demo test test-fast install system-deps core lint typecheck check bench clean

# Shared libraries Open3D's wheel loads at import time, and what the compiled core builds with
# (a C++17 compiler, Eigen's headers); installed only where missing.
SYSTEM_LIBS = libgl1 libgomp1 libusb-1.0-0 libegl1 libx11-6 g++ libeigen3-dev
# the Python headers of $(PYTHON) itself (Debian's python3-dev only serves Debian's python3)
PY_HEADERS := $(shell $(PYTHON) -c "import os, sysconfig; print('' if os.path.exists(os.path.join(sysconfig.get_paths()['include'], 'Python.h')) else 'python3-dev')" 2>/dev/null)

system-deps:
	@missing="$(PY_HEADERS)"; for p in $(SYSTEM_LIBS); do \
	  dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  echo "installing system libraries:$$missing"; \
	  SUDO=""; [ "$$(id -u)" -ne 0 ] && SUDO=sudo; \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing; \
	fi

# `pip install -e` builds the compiled core (scikit-build-core runs CMakeLists.txt; cmake and ninja
# come from PyPI where the machine has none), into build/ so that `make core` recompiles only
# what changed
$(STAMP): pyproject.toml CMakeLists.txt
	$(MAKE) system-deps
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	# optional: the kiss_matcher global method, where a wheel for this platform exists
	$(PY) -m pip install -q 'kiss-matcher>=1.0.2,<2' || echo "kiss-matcher is not available here: the kiss_matcher global method is off"
	touch $(STAMP)

install: $(STAMP)

# rebuild the compiled core after a C++ change (src/core), into the editable install
core: install
	$(PY) -m pip install -q --no-deps --no-build-isolation -e .

demo: install
	$(VENV)/bin/registration demo

# the whole suite, slow real-data runs included (what CI runs)
test: install
	$(PY) -m pytest -q -n 2 tests

# the developers' default: everything but the tests marked slow (long real-data runs, the wheel)
test-fast: install
	$(PY) -m pytest -q -n 2 -m "not slow" tests

# ruff, with the complexity rule (C901, max 12: pyproject.toml)
lint: install
	$(VENV)/bin/ruff check .

# mypy on the public API and the stage contracts (the files listed in pyproject.toml)
typecheck: install
	$(VENV)/bin/mypy

check: lint typecheck test

bench: install
	$(PY) scripts/bench_2d.py

clean:
	rm -rf $(VENV) build *.egg-info
