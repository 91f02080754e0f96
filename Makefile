# Fresh machine: python3, pip and apt. `make demo` and `make test` set everything up, then run.
# constraints.txt holds the exact versions CI tests with; pyproject.toml holds compatible ranges.
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.sitepose-installed
# Open3D needs libusb; the headless renderer needs EGL/GL (Mesa); the view's browser tests need Chromium.
APT_PKGS := libusb-1.0-0 libegl1 libgl1 libglib2.0-0 libgles2 libegl-mesa0 libgl1-mesa-dri chromium
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
JOBS ?= 2
EXTRAS := all,ray,dev

.PHONY: demo test lint fuzz bench constraints clean

$(VENV)/.apt-done:
	@mkdir -p $(VENV)
	@dpkg -s $(APT_PKGS) >/dev/null 2>&1 || { $(SUDO) apt-get update -qq && \
	  DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq --no-install-recommends $(APT_PKGS); }
	@touch $@

$(STAMP): pyproject.toml constraints.txt $(VENV)/.apt-done
	@[ -x $(PY) ] || python3 -m venv $(VENV)
	$(PY) -m pip install -q -c constraints.txt torch==2.13.0
	$(PY) -m pip install -q -c constraints.txt -e ".[$(EXTRAS)]"
	@touch $@

demo: $(STAMP)
	$(VENV)/bin/sitepose demo --out out/demo

test: $(STAMP)
	$(PY) -m pytest -n $(JOBS)

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests benchmarks
	$(VENV)/bin/mypy

# The long randomised sweep of every command over corrupted inputs (tests/fuzz), for local use.
fuzz: $(STAMP)
	SITEPOSE_FUZZ=long $(PY) -m pytest -n $(JOBS) tests/fuzz

# Every benchmark runs on one thread (the figures in the README and docs/).
BENCHES := markers lidar lidar_stream ergonomics synth keypoints keypoints_sequences
bench: $(STAMP)
	@for b in $(BENCHES); do echo "== $$b"; OMP_NUM_THREADS=1 $(PY) benchmarks/$$b.py || exit 1; done

# After a deliberate upgrade in the venv: record the exact versions that CI will then install.
constraints: $(STAMP)
	@{ echo "# The exact versions CI tests with (pip freeze of the Makefile's venv). Regenerate: make constraints"; \
	  $(VENV)/bin/pip freeze --exclude-editable | grep -v -e '^sitepose' -e '^-e'; } > constraints.txt

clean:
	rm -rf $(VENV) out
