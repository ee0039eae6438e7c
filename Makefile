# Fresh-machine entry points: `make repro` and `make test`.
VENV ?= .venv
PY := $(VENV)/bin/python
# dvc runs each stage's cmd in a shell: the recipes put the venv's console scripts
# (drift-data, drift, dvc) first on PATH, so no activated venv is needed.
BIN = $(abspath $(VENV))/bin
PIP := $(PY) -m pip
STAMP := $(VENV)/.installed
export DVC_NO_ANALYTICS := 1
# .dvc/config's site_cache_dir is relative, which DVC reads against the current folder:
# `dvc exp run --temp` / `--queue` run in another folder and then fail with "unable to
# open database file". An absolute path through the environment wins over the config.
export DVC_SITE_CACHE_DIR := $(abspath .dvc/site_cache)
export RAY_USAGE_STATS_ENABLED := 0
export MPLBACKEND := Agg

.PHONY: repro test lint pytest install sysdeps clean readme lock

$(PY):
	python3 -m venv $(VENV)
	$(PIP) install --quiet --upgrade pip

sysdeps:
	@if ldconfig -p 2>/dev/null | grep -q libusb-1.0.so.0; then :; \
	elif [ "$$(id -u)" = "0" ]; then \
	  echo "installing libusb-1.0-0 (needed by open3d-cpu)"; \
	  apt-get update -qq && apt-get install -y -qq libusb-1.0-0 >/dev/null; \
	else \
	  echo "open3d-cpu needs the system library libusb-1.0-0: run 'sudo apt-get install -y libusb-1.0-0' and retry" >&2; exit 1; \
	fi

# Reinstall only when the project definition changes.
$(STAMP): pyproject.toml requirements.lock | $(PY)
	$(MAKE) sysdeps
	$(PIP) install --quiet torch==2.13.0
	$(PIP) install --quiet -c requirements.lock -e '.[dev]'
	# Ouster packet decoding (pipeline/io/packets.py). ouster-sdk 1.0.1's metadata pins
	# rosbags==0.9.23 and click<8.1.8, which would downgrade the project's rosbags>=0.10;
	# its packet decoding needs only numpy, so it is installed without its pins.
	$(PIP) install --quiet --no-deps 'ouster-sdk==1.0.1'
	touch $(STAMP)

install: $(STAMP)

repro: install
	PATH="$(BIN):$$PATH" $(BIN)/dvc repro

lint: install
	$(VENV)/bin/ruff check pipeline drift schemas tests bench
	$(VENV)/bin/ruff format --check pipeline drift schemas tests bench
	$(VENV)/bin/mypy pipeline drift schemas

pytest: install
	$(VENV)/bin/pytest -n 2 -q --durations=15

test: lint pytest

readme: install
	PATH="$(BIN):$$PATH" $(BIN)/drift report --readme

# the installed versions, after a change to pyproject.toml's dependencies
lock: install
	{ sed -n '1,3p' requirements.lock; $(PIP) freeze --exclude-editable | sed 's/^torch==\([^+]*\)+.*/torch==\1/'; } > requirements.lock.tmp
	mv requirements.lock.tmp requirements.lock

clean:
	rm -rf $(VENV)
