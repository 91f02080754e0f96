# Fresh machine: python3, pip and apt. `make demo` and `make test` set everything up, then run.
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.sitepose-installed
APT_PKGS := libusb-1.0-0 libegl1 libgl1 libglib2.0-0 libgles2 libegl-mesa0 libgl1-mesa-dri
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
JOBS ?= 2

.PHONY: demo test lint bench clean

$(VENV)/.apt-done:
	@mkdir -p $(VENV)
	@dpkg -s $(APT_PKGS) >/dev/null 2>&1 || { $(SUDO) apt-get update -qq && \
	  DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq --no-install-recommends $(APT_PKGS); }
	@touch $@

$(STAMP): pyproject.toml $(VENV)/.apt-done
	@[ -x $(PY) ] || python3 -m venv $(VENV)
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e ".[dev]"
	@touch $@

demo: $(STAMP)
	$(VENV)/bin/sitepose demo --out out/demo

test: $(STAMP)
	$(PY) -m pytest -n $(JOBS)

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests benchmarks

# Every benchmark runs on one thread (the figures in the README).
bench: $(STAMP)
	OMP_NUM_THREADS=1 $(PY) benchmarks/markers.py
	OMP_NUM_THREADS=1 $(PY) benchmarks/lidar.py
	OMP_NUM_THREADS=1 $(PY) benchmarks/ergonomics.py
	OMP_NUM_THREADS=1 $(PY) benchmarks/synth.py
	OMP_NUM_THREADS=1 $(PY) benchmarks/keypoints.py
	OMP_NUM_THREADS=1 $(PY) benchmarks/keypoints_sequences.py

clean:
	rm -rf $(VENV) out
