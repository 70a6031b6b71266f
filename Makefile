# quadgait — `make help` lists the targets. The two a new user needs: `make demo`, `make test`.
SHELL := /bin/bash
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
# Offscreen rendering without a display or GPU: EGL through Mesa's software rasterizer.
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= $(MUJOCO_GL)
OUT ?= out/demo

.DEFAULT_GOAL := help
.PHONY: help setup check-lock lock upgrade-lock build gl-deps demo report test test-rust test-python lint lint-rust lint-python \
        test-slow fuzz bench clean report-selector train-selector evaluate-selector warm-start \
        scoreboard

help: ## List the targets with what they do
	@grep -hE '^[a-zA-Z_-]+:.*## ' $(MAKEFILE_LIST) | \
		awk 'BEGIN {FS = ":.*## "}; {printf "  \033[36m%-12s\033[0m %s\n", $$1, $$2}'

# The Python side is installed exactly from requirements.lock (every package pinned, with hashes,
# for Linux x86-64 and Python 3.11), by uv, itself pinned in the lock. `make lock` refreshes it.
LOCK := requirements.lock
UV := $(VENV)/bin/uv
LOCK_FLAGS := --all-extras --generate-hashes --python-version 3.11 \
	--python-platform x86_64-unknown-linux-gnu --quiet

check-lock: ## Fail in one line if pyproject.toml changed since requirements.lock was made
	@$(PYTHON) .ci/lock.py check $(LOCK)

$(UV):
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet "$$(grep -E '^uv==' $(LOCK) | cut -d' ' -f1)"

$(VENV)/.installed: $(LOCK) pyproject.toml Cargo.toml Cargo.lock rust-toolchain.toml | check-lock $(UV)
	@command -v cargo >/dev/null || { echo "error: cargo not found: install Rust (rustup) first" >&2; exit 1; }
	$(UV) pip sync --quiet --require-hashes --python $(PY) $(LOCK)
	$(UV) pip install --quiet --no-deps --no-build-isolation --python $(PY) -e .
	touch $@

lock: $(UV) ## Re-resolve requirements.lock after a change of pyproject.toml (keeps the pins that still fit)
	$(UV) pip compile pyproject.toml $(LOCK_FLAGS) -o $(LOCK)
	$(PYTHON) .ci/lock.py stamp $(LOCK)

upgrade-lock: $(UV) ## Move every pin of requirements.lock to the newest release (then rerun the reports: README)
	$(UV) pip compile pyproject.toml $(LOCK_FLAGS) --upgrade -o $(LOCK)
	$(PYTHON) .ci/lock.py stamp $(LOCK)

setup: check-lock $(VENV)/.installed gl-deps ## Create .venv, install the Python deps and build the native module
	@$(MAKE) --no-print-directory build

build: $(VENV)/.installed ## Rebuild the native module (envs/_core) in place after Rust changes
	VIRTUAL_ENV=$(abspath $(VENV)) $(VENV)/bin/maturin develop --release --skip-install --quiet

gl-deps: ## Install Mesa's EGL (offscreen rendering) if missing (Debian, as root)
	@if ldconfig -p | grep -q 'libEGL_mesa.so.0' && ls /usr/lib/*/dri/swrast_dri.so >/dev/null 2>&1; then :; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
		echo "installing Mesa EGL for offscreen rendering"; \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
			libegl1 libegl-mesa0 libgl1-mesa-dri libgles2 >/dev/null; \
	else echo "warning: no Mesa EGL found; rendering needs libegl1 libegl-mesa0 libgl1-mesa-dri (or set MUJOCO_GL=osmesa)" >&2; fi

demo: setup ## Set up, then render the robot on the demo course and simulate it (writes $(OUT)/)
	$(VENV)/bin/quadgait demo --out $(OUT)

lint-rust:
	cargo fmt --all --check
	cargo clippy --workspace --all-targets -- -D warnings
	RUSTDOCFLAGS="-D warnings" cargo doc --no-deps

lint-python: $(VENV)/.installed
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy
	$(PY) -m mypy.stubtest envs._core

lint: lint-rust lint-python ## Formatting, clippy, ruff, mypy and the native stub check

test-rust:
	cargo test

test-python:
	$(PY) -m pytest -m "not slow" -q

test: check-lock setup ## Set up, then run every check and the default (fast) test suite
	@$(MAKE) --no-print-directory lint test-rust test-python

fuzz: setup ## The property tests at length (thousands of cases per entry point, Python and Rust)
	QUADGAIT_FUZZ_EXAMPLES=2000 $(PY) -m pytest -q tests/test_fuzz.py -p no:cacheprovider
	PROPTEST_CASES=5000 cargo test --release -p quadgait --test fuzz

test-slow: setup ## The slow tests (long simulations; the `onnx` feature's tract build, about 12 min), run on purpose
	$(PY) -m pytest -m slow -q
	cargo test --release -p quadgait --features onnx --test onnx_policy

report: setup ## Run the paper's experiments (about 15 min on 2 cores) and write reports/paper/README.md
	$(VENV)/bin/quadgait report --out reports/paper

report-selector: setup ## The gait-selection benchmark: maps, rule tuning, every baseline × family (reports/selector/)
	$(PY) -m training.benchmark

SEEDS ?= 0 1 2 3 4
FAMILY ?= mixture-warm
SHIP ?= mixed-ppo
WARM_START := runs/warm_start/hindsight.npz
train-selector: setup ## Train the PPO gait selector, one run per seed (runs/selector/$(FAMILY)/seed-S; resumes)
	for s in $(SEEDS); do \
		d=runs/selector/$(FAMILY)/seed-$$s; \
		if [ -f $$d/checkpoint/state.json ]; then r=--resume; else r=; \
			if grep -q '^warm_start' configs/selector/$(FAMILY).toml && [ ! -f $(WARM_START) ]; then \
				$(MAKE) --no-print-directory warm-start || exit 1; fi; \
		fi; \
		$(VENV)/bin/quadgait train --config configs/selector/$(FAMILY).toml --seed $$s $$r --accept-commit --out $$d || exit 1; \
	done

warm-start: setup ## The hindsight oracle's decisions on 64 training courses of paper and mixed (runs/warm_start/hindsight.npz), for configs/selector/mixture-warm.toml
	$(PY) -m training.warm_start --families paper mixed --courses 64 --out $(WARM_START)

evaluate-selector: setup ## Every trained seed as an arm of the benchmark, its curve in the report; ships the best-validated seed's policy
	$(PY) -m training.publish_runs --family $(FAMILY) --seeds $(SEEDS) --ship $(SHIP)

scoreboard: setup ## Every result table at one commit, in order: the benchmark, the learned arm's seeds (trained first), the deployment rows, the steep course, README's tables (about 3 h on 2 cores)
	@$(PY) -c 'import sys; from envs.provenance import code_changed; sys.exit(code_changed())' || \
		{ echo "error: commit the code first: every result is stamped with the commit" >&2; exit 1; }
	$(PY) -m training.benchmark --force
	$(PY) -m training.publish_runs --family $(FAMILY) --seeds $(SEEDS) --ship $(SHIP) --force
	rm -rf reports/selector/results/*@deployed
	$(PY) -m training.benchmark --deployed --selectors
	$(VENV)/bin/quadgait report --out reports/paper --only steep
	$(VENV)/bin/quadgait report readme

bench: setup ## Physics cost and fidelity of the simulation options (JSON in out/bench/)
	$(VENV)/bin/quadgait bench physics --out out/bench/physics.json

clean: ## Remove build outputs (keeps .venv)
	cargo clean
	rm -rf out envs/_core*.so .pytest_cache .mypy_cache .ruff_cache
