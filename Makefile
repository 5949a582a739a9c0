# The few commands a newcomer needs. Everything installs into .venv from nothing.
SHELL := /bin/bash
# A working Python 3.12 (LeRobot needs >= 3.12); pyenv shims without a selected version fail,
# so candidates are tried until one runs.
PYTHON ?= $(shell for p in python3.12 $$HOME/.pyenv/versions/3.12*/bin/python3.12 /usr/bin/python3.12 /usr/local/bin/python3.12; do $$p -c 'import sys' >/dev/null 2>&1 && { echo $$p; break; }; done)
VENV := .venv
BIN := $(VENV)/bin
EXTRAS := data,lerobot,vac,report,rlds,torch,slurm,docs,dev
# The Meta-World harness: its own package (metaworld, gymnasium), installed editable.
HARNESS := benchmarks/metaworld
STAMP := $(VENV)/.installed-$(EXTRAS)

.PHONY: setup system-deps demo test test-fast lint format docs bench bench-all clean

$(STAMP): pyproject.toml $(HARNESS)/pyproject.toml
	@test -n "$(PYTHON)" || { echo "error: Python 3.12 not found (set PYTHON=/path/to/python3.12)"; exit 1; }
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[$(EXTRAS)]'
	$(BIN)/pip install --quiet -e $(HARNESS)
	touch $@

# System libraries: FFmpeg (torchcodec video decoding), EGL/Mesa (headless MuJoCo rendering
# for the Meta-World harness), Chromium (the HTML report's rendering test).
SYSTEM_PACKAGES := ffmpeg libegl1 libegl-mesa0 libgl1-mesa-dri chromium
system-deps:
	@missing=$$(for p in $(SYSTEM_PACKAGES); do dpkg-query -W -f='$${Status}' $$p 2>/dev/null | grep -q "ok installed" || echo $$p; done); \
	if [ -n "$$missing" ]; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    echo "installing $$missing (apt)"; apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing >/dev/null; \
	  else echo "warning: missing system packages: $$missing (apt-get install them)"; fi; \
	fi

setup: system-deps $(STAMP)

demo: setup  ## the main job on a small default input
	$(BIN)/frameskip demo

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

test: lint docs  ## lint, the documentation site (strict), then the whole test suite
	$(BIN)/pytest -q

test-fast: setup  ## the fast core only (no slow or integration tests), in seconds
	$(BIN)/pytest -q -m "not slow and not integration"

# The documentation site into site/, offline. Strict (mkdocs.yml): a broken link or anchor,
# a page missing from the nav, a reference that does not resolve or a docstring that does
# not render fails the build. (No --quiet: it hides the warnings strict mode counts.)
docs: setup
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict
	@echo "docs: site/index.html (open it as a file, search included; or serve it: python -m http.server -d site 8000)"

format: setup
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

bench: setup  ## the method core and the cache build, a minute
	$(BIN)/python benchmarks/bench_core.py
	$(BIN)/python benchmarks/bench_cache.py

# Every benchmark once (about 15 minutes on 2 cores), outputs and loads under bench-logs/.
bench-all: setup
	PYTHON=$(BIN)/python benchmarks/run_all.sh

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache build site src/*.egg-info
