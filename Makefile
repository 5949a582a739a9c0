# The few commands a newcomer needs. Everything installs into .venv from nothing.
SHELL := /bin/bash
# A working Python 3.12 (LeRobot needs >= 3.12); pyenv shims without a selected version fail,
# so candidates are tried until one runs.
PYTHON ?= $(shell for p in python3.12 $$HOME/.pyenv/versions/3.12*/bin/python3.12 /usr/bin/python3.12 /usr/local/bin/python3.12; do $$p -c 'import sys' >/dev/null 2>&1 && { echo $$p; break; }; done)
VENV := .venv
BIN := $(VENV)/bin
EXTRAS := data,lerobot,vac,report,bench,dev
STAMP := $(VENV)/.installed-$(EXTRAS)

.PHONY: setup system-deps demo test lint format bench clean

$(STAMP): pyproject.toml
	@test -n "$(PYTHON)" || { echo "error: Python 3.12 not found (set PYTHON=/path/to/python3.12)"; exit 1; }
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[$(EXTRAS)]'
	touch $@

# FFmpeg's shared libraries let torchcodec (LeRobot's default video decoder) decode video.
system-deps:
	@command -v ffmpeg >/dev/null 2>&1 || { \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    echo "installing ffmpeg (apt)"; apt-get update -qq && apt-get install -y -qq ffmpeg >/dev/null; \
	  else echo "warning: ffmpeg not found; install it for video decoding (apt-get install ffmpeg)"; fi; }

setup: system-deps $(STAMP)

demo: setup  ## the main job on a small default input
	$(BIN)/frameskip demo

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

test: lint  ## lint, then the whole test suite
	$(BIN)/pytest -q

format: setup
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

bench: setup
	$(BIN)/python benchmarks/bench_core.py
	$(BIN)/python benchmarks/bench_cache.py

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache build src/*.egg-info
