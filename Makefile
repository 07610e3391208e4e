# Troupe: the targets that README.md and .ci/run use.
#
#   make setup   install what is missing (apt packages, .venv, the project, npm packages, models); idempotent
#   make models  fetch the learned-evidence models (into TROUPE_MODEL_DIR or ~/.cache/troupe/models); idempotent
#   make test    setup, ruff check, mypy, pytest (no tests collected is a failure)
#   make run     setup, then the demo (`troupe demo`)
#   make bench   setup, then the benchmark suite (benchmarks/suite.py: docs/BENCHMARKS.md)
#   make clean   remove caches, build outputs and the venv
#
# Variables: PYTHON (interpreter that makes the venv), PYTEST_ARGS (e.g. "-m 'not slow'"),
# DEMO_ARGS, BENCH_ARGS (e.g. "--quick" or "--only scaling"); PYTEST, RUFF and MYPY name the tools
# (tests of this Makefile replace them).

SHELL := bash
.SHELLFLAGS := -eu -o pipefail -c
.DEFAULT_GOAL := help
.ONESHELL:
MAKEFLAGS += --no-print-directory

PYTHON ?= python3
VENV := .venv
VENV_PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
VIEWER := client/viewer

# Runtime libraries Open3D's wheel loads (USB camera, OpenGL/EGL, OpenMP); docker-compose to
# validate docker/docker-compose.yml; chromium (+ a font) for the viewer's browser tests.
APT_PACKAGES := libusb-1.0-0 libgl1 libgomp1 libegl1 docker-compose chromium fonts-dejavu-core

# Packages ruff checks; only those that exist are passed on.
LINT_PATHS := $(wildcard api server worker client tests benchmarks)
PYTEST_ARGS ?=
DEMO_ARGS ?=
BENCH_ARGS ?=
PYTEST ?= $(VENV)/bin/pytest
RUFF ?= $(VENV)/bin/ruff
MYPY ?= $(VENV)/bin/mypy

SUDO := $(shell [ "$$(id -u)" -eq 0 ] || echo sudo)

.PHONY: help setup apt npm models test run bench clean

help:
	@sed -n 's/^#   //p' Makefile

setup: apt $(STAMP) npm models

# (a) apt packages: ask dpkg first; update and install only what is missing.
apt:
	@missing=""
	for pkg in $(APT_PACKAGES); do
	  dpkg -s "$$pkg" >/dev/null 2>&1 || missing="$$missing $$pkg"
	done
	# A venv needs a python3 with venv and ensurepip (Debian ships them as python3-venv).
	if ! $(PYTHON) -c 'import venv, ensurepip' >/dev/null 2>&1; then
	  missing="$$missing python3 python3-venv"
	fi
	if [ -f $(VIEWER)/package.json ] && ! command -v npm >/dev/null 2>&1; then
	  missing="$$missing nodejs npm"
	fi
	if [ -n "$$missing" ]; then
	  echo "setup: installing apt packages:$$missing"
	  $(SUDO) env DEBIAN_FRONTEND=noninteractive apt-get update -q
	  $(SUDO) env DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends $$missing
	fi

# (b) the virtual environment, made once.
$(VENV_PY): | apt
	$(PYTHON) -m venv $(VENV)

# (c) the project, editable with its dev extras, reinstalled when pyproject.toml changes.
$(STAMP): pyproject.toml | $(VENV_PY)
	$(VENV_PY) -m pip install -q -e '.[dev]'
	touch $@

# (d) the web viewer's npm packages, once client/viewer/package.json exists.
npm:
	@if [ -f $(VIEWER)/package.json ]; then
	  stamp=$(VIEWER)/node_modules/.installed-stamp
	  if [ ! -f "$$stamp" ] || [ $(VIEWER)/package.json -nt "$$stamp" ] \
	     || { [ -f $(VIEWER)/package-lock.json ] && [ $(VIEWER)/package-lock.json -nt "$$stamp" ]; }; then
	    if [ -f $(VIEWER)/package-lock.json ]; then
	      (cd $(VIEWER) && npm ci --no-audit --no-fund)
	    else
	      (cd $(VIEWER) && npm install --no-audit --no-fund)
	    fi
	    mkdir -p $(VIEWER)/node_modules
	    touch "$$stamp"
	  fi
	fi

# (e) the learned-evidence models (BlazePose, from the mediapipe wheel, sha256-checked; see
# worker/vision/learned/models.py): nothing happens when they are there and match.
models: $(STAMP)
	$(VENV_PY) -m worker.vision.learned

test: setup
	@echo "+ ruff check $(LINT_PATHS)"
	$(RUFF) check $(LINT_PATHS)
	echo "+ mypy"
	$(MYPY)
	echo "+ pytest $(PYTEST_ARGS)"
	rc=0
	TROUPE_REQUIRE_VALIDATOR=1 TROUPE_REQUIRE_BROWSER=1 $(PYTEST) -p no:cacheprovider $(PYTEST_ARGS) || rc=$$?
	if [ "$$rc" -eq 5 ]; then
	  echo "make test: pytest collected no tests; that counts as a failure" >&2
	fi
	exit "$$rc"

run: setup
	$(VENV)/bin/troupe demo $(DEMO_ARGS)

bench: setup
	$(VENV_PY) benchmarks/suite.py $(BENCH_ARGS)

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .mypy_cache build dist *.egg-info
	find . -name node_modules -prune -o -name __pycache__ -type d -prune -exec rm -rf {} +
