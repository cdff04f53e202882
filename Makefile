# mocap-pf developer commands. `make test` is what CI runs (.ci/run).
VENV ?= .venv
PY := $(VENV)/bin/python
HOST ?= 127.0.0.1
PORT ?= 8000
WORKERS ?= 1

.PHONY: setup browser test lint run bench

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[service,dev]'
	# aniposelib writes the calibration tests' TOML (test-only): its light deps, then itself
	# without the rest (opencv-contrib-python would clash with the headless cv2; jax is 600 MB)
	$(PY) -m pip install -q toml pandas
	$(PY) -m pip install -q --no-deps aniposelib
	touch $@

# The dashboard's end-to-end tests drive Debian's Chromium (no browser download).
browser:
	@command -v chromium >/dev/null || { \
	  echo "installing Debian's chromium for the dashboard tests"; \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium) \
	    >/dev/null || { echo "could not install chromium: run 'apt-get install chromium' as root"; exit 1; }; }

lint: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy
	$(VENV)/bin/lint-imports

test: lint browser
	$(PY) -m pytest

# The API with $(WORKERS) worker(s) on SQLite (./data/mocap.sqlite by default); Ctrl-C stops both.
run: setup
	$(PY) -m api --host $(HOST) --port $(PORT) --workers $(WORKERS)

bench: setup
	$(PY) bench/bench_engine.py
