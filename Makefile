# ropa — the two commands a new user needs are `make demo` and `make test` (see README.md).
# Both set up what they need and are idempotent:
#   * Debian packages (software Vulkan for the headless renderer) when missing;
#   * a Python virtual environment built from the pinned python/requirements*.txt, kept OUTSIDE the
#     checkout in a cache directory keyed by a hash of those files, so a fresh clone on the same machine
#     reuses it. Override the location with ROPA_VENV=/path (used as is) or ROPA_CACHE=/dir.

SHELL := /bin/bash
.SHELLFLAGS := -eu -o pipefail -c
.DEFAULT_GOAL := help

PYTHON ?= python3
REQS := $(sort $(wildcard python/requirements*.txt))
REQ_HASH := $(shell cat $(REQS) | sha256sum | cut -c1-16)
ROPA_CACHE ?= $(or $(XDG_CACHE_HOME),$(HOME)/.cache)/ropa
ROPA_VENV ?= $(ROPA_CACHE)/venv-$(REQ_HASH)
VENV_OK := $(ROPA_VENV)/.ropa-requirements-ok
APT_PACKAGES := mesa-vulkan-drivers libvulkan1 libegl1 libegl-mesa0 libgl1-mesa-dri libhdf5-dev ffmpeg
CARGO ?= cargo
export ROPA_VENV
# pyo3 (src/synth) builds against, and embeds, the venv's Python (CPython 3.11 from pyenv, built with
# --enable-shared, so libpython3.11.so exists; build.rs sets an rpath to it).
export PYO3_PYTHON := $(ROPA_VENV)/bin/python

.PHONY: help demo test sysdeps venv lerobot-venv lerobot06-venv build check fmt bench bench-pyrender bench-perturb-baseline contact-sweep fuzz faults test-slurm test-ray test-devices test-cluster clean-venv

help:
	@echo "make demo   - set up and run ropa on the bundled demo"
	@echo "make test   - set up and run every test (Rust and Python)"
	@echo "make bench  - run the criterion benchmarks"
	@echo "make bench-pyrender - the pyrender baseline for the render bench (own venv)"
	@echo "make bench-perturb-baseline - the D-CODA-style scipy + roboticstoolbox baseline for the perturb bench (own venv)"
	@echo "make fuzz   - 1,000,000 mutated inputs per reader (MCAP, URDF, task config) and 5,000,000 CDR messages"
	@echo "make faults - the long fault-injection run (kill -9 at random moments, write failures) of ropa augment"
	@echo "make test-slurm - a one-node Slurm cluster (installed and started here, root or sudo): the demo in 4 array tasks, one requeued mid-run, merged = one run"
	@echo "make test-ray - a local Ray cluster (own venv): the demo in 4 shards, one failing once, merged = one run"
	@echo "make test-devices - ropa augment --devices 0,1 (one shard process per device, then merge) = one run"
	@echo "make test-cluster - all three"
	@echo "make lerobot06-venv - lerobot 0.6.2 from its source (depth features; optional, used by make test when present)"
	@echo "make contact-sweep - contact detection with the defaults on the twin and on MuJoCo episodes: the F1 / onset table"
	@echo "virtual environment: $(ROPA_VENV)"

# Debian packages, installed only when missing (root, or sudo when available).
sysdeps:
	@missing=""; for p in $(APT_PACKAGES); do \
	  dpkg-query -W -f='$${Status}' "$$p" 2>/dev/null | grep -q "install ok installed" || missing="$$missing $$p"; \
	done; \
	if [ -n "$$missing" ]; then \
	  echo "installing Debian packages:$$missing"; \
	  if [ "$$(id -u)" = 0 ]; then SUDO=""; elif command -v sudo >/dev/null; then SUDO=sudo; \
	  else echo "error: need root or sudo to install:$$missing" >&2; exit 1; fi; \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing; \
	fi

# The virtual environment: the marker file holds the hash of the pinned requirements. Another hash
# (stale) or a half-built one (marker "building") is rebuilt from scratch; a directory that ropa did not
# create (no marker: for example ROPA_VENV pointing at your own environment) is never deleted, only
# installed into. File times play no part, so a fresh clone reuses the cached environment.
venv:
	@state="$$(cat "$(VENV_OK)" 2>/dev/null || true)"; \
	if [ "$$state" != "$(REQ_HASH)" ]; then \
	  echo "setting up Python environment $(ROPA_VENV) (requirements $(REQ_HASH))"; \
	  if [ -n "$$state" ]; then rm -rf "$(ROPA_VENV)"; fi; \
	  [ -x "$(ROPA_VENV)/bin/python" ] || $(PYTHON) -m venv "$(ROPA_VENV)"; \
	  echo building > "$(VENV_OK)"; \
	  "$(ROPA_VENV)/bin/python" -m pip install --quiet --upgrade pip; \
	  "$(ROPA_VENV)/bin/python" -m pip install --quiet $(addprefix -r ,$(REQS)); \
	  echo "$(REQ_HASH)" > "$(VENV_OK)"; \
	fi

build: venv
	$(CARGO) build --release --locked

check: venv
	$(CARGO) fmt --all -- --check
	$(CARGO) clippy --all-targets --locked -- -D warnings

# LeRobot's own library, the reference ropa's LeRobot reading is checked against, in its own
# environment (scripts/lerobot-requirements.txt: its pins clash with python/requirements.txt). Like the
# main one: keyed by the requirements' hash; a directory without ropa's marker is never deleted.
LEROBOT_REQ_HASH := $(shell sha256sum scripts/lerobot-requirements.txt | cut -c1-16)
LEROBOT_VENV ?= $(ROPA_CACHE)/venv-lerobot-$(LEROBOT_REQ_HASH)
export LEROBOT_VENV
lerobot-venv:
	@state="$$(cat "$(LEROBOT_VENV)/.ropa-requirements-ok" 2>/dev/null || true)"; \
	if [ "$$state" != "$(LEROBOT_REQ_HASH)" ]; then \
	  echo "setting up LeRobot's environment $(LEROBOT_VENV)"; \
	  if [ -n "$$state" ]; then rm -rf "$(LEROBOT_VENV)"; fi; \
	  [ -x "$(LEROBOT_VENV)/bin/python" ] || $(PYTHON) -m venv "$(LEROBOT_VENV)"; \
	  echo building > "$(LEROBOT_VENV)/.ropa-requirements-ok"; \
	  "$(LEROBOT_VENV)/bin/python" -m pip install --quiet --upgrade pip; \
	  "$(LEROBOT_VENV)/bin/python" -m pip install --quiet -r scripts/lerobot-requirements.txt; \
	  echo "$(LEROBOT_REQ_HASH)" > "$(LEROBOT_VENV)/.ropa-requirements-ok"; \
	fi

# LeRobot >= 0.6 (depth) is not on the package registry: scripts/lerobot06-venv.sh installs it from its
# source. Optional: when it exists, make test also runs lerobot 0.6.2 on the depth datasets ropa writes
# (tests/lerobot_depth.rs); without it those checks say they were skipped.
LEROBOT06_VENV ?= $(ROPA_CACHE)/venv-lerobot06
ifneq ($(wildcard $(LEROBOT06_VENV)/bin/python),)
export LEROBOT06_VENV
endif
lerobot06-venv:
	LEROBOT06_VENV="$(LEROBOT06_VENV)" scripts/lerobot06-venv.sh

test: sysdeps venv lerobot-venv check
	$(CARGO) build --locked --bin ropa
	ROPA_BIN="$(CURDIR)/target/debug/ropa" $(CARGO) test --locked
	ROPA_BIN="$(CURDIR)/target/debug/ropa" "$(ROPA_VENV)/bin/python" -m pytest -q python/tests $(wildcard tests/python)

bench: sysdeps venv
	ROPA_VENV="$(ROPA_VENV)" $(CARGO) bench --locked

# pyrender baseline (benches/pyrender_baseline.py) in its own environment: its pins clash with the
# test environment's (numpy < 2), see benches/pyrender-requirements.txt.
PYRENDER_REQ_HASH := $(shell sha256sum benches/pyrender-requirements.txt | cut -c1-16)
PYRENDER_VENV ?= $(ROPA_CACHE)/venv-pyrender-$(PYRENDER_REQ_HASH)
bench-pyrender: sysdeps
	@if [ "$$(cat "$(PYRENDER_VENV)/.ropa-requirements-ok" 2>/dev/null || true)" != "$(PYRENDER_REQ_HASH)" ]; then \
	  rm -rf "$(PYRENDER_VENV)"; $(PYTHON) -m venv "$(PYRENDER_VENV)"; \
	  "$(PYRENDER_VENV)/bin/python" -m pip install --quiet -r benches/pyrender-requirements.txt; \
	  echo "$(PYRENDER_REQ_HASH)" > "$(PYRENDER_VENV)/.ropa-requirements-ok"; \
	fi
	PYOPENGL_PLATFORM=egl "$(PYRENDER_VENV)/bin/python" benches/pyrender_baseline.py

# D-CODA-style contact-state baseline (benches/perturb_baseline.py: scipy dual_annealing +
# roboticstoolbox IK) in its own environment, built like the pyrender one from its pinned file.
PERTURB_REQ_HASH := $(shell sha256sum benches/perturb-requirements.txt | cut -c1-16)
PERTURB_VENV ?= $(ROPA_CACHE)/venv-perturb-$(PERTURB_REQ_HASH)
bench-perturb-baseline:
	@if [ "$$(cat "$(PERTURB_VENV)/.ropa-requirements-ok" 2>/dev/null || true)" != "$(PERTURB_REQ_HASH)" ]; then \
	  rm -rf "$(PERTURB_VENV)"; $(PYTHON) -m venv "$(PERTURB_VENV)"; \
	  "$(PERTURB_VENV)/bin/python" -m pip install --quiet -r benches/perturb-requirements.txt; \
	  echo "$(PERTURB_REQ_HASH)" > "$(PERTURB_VENV)/.ropa-requirements-ok"; \
	fi
	"$(PERTURB_VENV)/bin/python" benches/perturb_baseline.py

# fuzzing on stable Rust: mutated real inputs, each reader must return Ok or Err (tests/fuzz_inputs.rs,
# tests/cdr_fuzz.rs); a failing input is kept for tests/fixtures/fuzz/, which make test replays
fuzz: sysdeps venv
	ROPA_FUZZ_ITERS=1000000 $(CARGO) test --locked --release --test fuzz_inputs -- --nocapture --test-threads 1
	$(CARGO) test --locked --release --test cdr_fuzz -- --ignored --nocapture

# fault injection (tests/augment_e2e.rs fault_*): 50 kill -9 cycles of ropa augment, each resumed; disk full (tmpfs)
faults: sysdeps venv
	ROPA_VENV="$(ROPA_VENV)" ROPA_FAULT_CYCLES=50 $(CARGO) test --locked --test augment_e2e fault_ -- --nocapture --test-threads 1

# contact detection with the default settings: twin episodes of 60..480 steps x seeds 0-9, MuJoCo
# episodes at 20 and 50 Hz (tests/contact_defaults.rs prints the table; about 10 minutes)
contact-sweep: sysdeps venv
	ROPA_VENV="$(ROPA_VENV)" $(CARGO) test --locked --test contact_defaults -- --ignored --nocapture --test-threads 1

# scale-out (scripts/cluster_test.sh): the demo sharded and merged must equal one run byte for byte
test-slurm: sysdeps venv build
	./scripts/cluster_test.sh slurm

# the Ray launcher's own environment (scripts/ray-requirements.txt: Ray only), built like the pyrender one
RAY_REQ_HASH := $(shell sha256sum scripts/ray-requirements.txt | cut -c1-16)
RAY_VENV ?= $(ROPA_CACHE)/venv-ray-$(RAY_REQ_HASH)
test-ray: sysdeps venv build
	@if [ "$$(cat "$(RAY_VENV)/.ropa-requirements-ok" 2>/dev/null || true)" != "$(RAY_REQ_HASH)" ]; then \
	  rm -rf "$(RAY_VENV)"; $(PYTHON) -m venv "$(RAY_VENV)"; \
	  "$(RAY_VENV)/bin/python" -m pip install --quiet -r scripts/ray-requirements.txt; \
	  echo "$(RAY_REQ_HASH)" > "$(RAY_VENV)/.ropa-requirements-ok"; \
	fi
	RAY_VENV="$(RAY_VENV)" ./scripts/cluster_test.sh ray

test-devices: sysdeps venv build
	./scripts/cluster_test.sh devices

test-cluster: test-devices test-ray test-slurm

demo: sysdeps venv build
	./scripts/demo.sh

clean-venv:
	rm -rf "$(ROPA_VENV)"
