# Developer entry points. Every target runs with loopback-only DDS discovery and a fixed domain
# unless the caller sets them (e.g. `make run ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`).
# Workspace commands run through scripts/ws-env.sh (venv + colcon overlay), not a login shell.

SHELL := /bin/bash
.SHELLFLAGS := -eu -o pipefail -c
.DEFAULT_GOAL := help

export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
export ROS_DOMAIN_ID ?= 42

# Any CPython 3.10-3.13 works (the ROS wheels exist for those), e.g. PYTHON=python3.12.
PYTHON ?= python3.11
VENV := .venv
WS_ENV := scripts/ws-env.sh
# The stamp names the requirements' content: editing requirements.txt reinstalls, touching it
# does not, and a second run finds the stamp and installs nothing.
REQ_SHA := $(shell sha256sum requirements.txt | cut -d' ' -f1)
STAMP := $(VENV)/.stamp-$(REQ_SHA)
COLCON_BUILD_ARGS := --symlink-install --base-paths ../src --event-handlers console_cohesion-
PYTEST_ARGS ?=

.PHONY: help setup mario-setup mario-setup-if-possible build run train evaluate reel experiment \
	test test-fast bench lint clean

help:
	@echo 'make setup  create .venv ($(PYTHON)) and install requirements.txt (once per content)'
	@echo 'make mario-setup  create .venv-mario (Python 3.13: $$MARIO_PYTHON, python3.13 on PATH or'
	@echo '            pyenv 3.13.0) with requirements-mario.txt: the Mario emulator workers'
	@echo 'make build  colcon build of src/* into ros2_ws/ (symlink install)'
	@echo 'make run    setup + build, then idrrl-bringup: sim + learner + recorder, episodes recorded'
	@echo 'make train  setup + build, then train the arm through the graph until its greedy policy'
	@echo '            balances 60 s from every start (or 3,000 episodes); TRAIN_RUN_ID=... names it'
	@echo 'make evaluate RUN=runs/ID  balance time per start of a run'"'"'s checkpoint'
	@echo 'make reel RUN=bags/ID  open a recorded run (or an episode bag) in the reel annotator'
	@echo 'Every command by name in your shell: source scripts/activate'
	@echo 'make experiment  setup + build, then idrrl-experiment main --quick (in-process MC3D)'
	@echo 'make test   setup + build, then pytest over src/*/test and tests/'
	@echo 'make test-fast  the unit lane only (LANE=ros|gui|e2e|study for another lane)'
	@echo 'make bench  setup + build + requirements-bench.txt (the peer), then every bench/*.py'
	@echo 'make lint   ruff check and mypy (scripts/typecheck.sh)'
	@echo 'make clean  remove ros2_ws/build, ros2_ws/install and ros2_ws/log'

setup: $(STAMP)

# No prerequisites on purpose: the file name carries the requirements' hash.
$(STAMP):
	@test -x $(VENV)/bin/python || $(PYTHON) -m venv $(VENV)
	@# pip warns about each missing local index directory of this machine's pip config: noise.
	$(VENV)/bin/python -m pip install --quiet --upgrade pip 2>&1 \
		| { grep -v 'is ignored: it is neither a file nor a directory' || true; }
	$(VENV)/bin/python -m pip install --quiet -r requirements.txt 2>&1 \
		| { grep -v 'is ignored: it is neither a file nor a directory' || true; }
	rm -f $(VENV)/.stamp-*
	touch $@

# The Mario domain's emulator (nes-py, gym-super-mario-bros) needs Python 3.13; the learner stays
# on $(PYTHON) and runs the emulators as worker processes of .venv-mario (docs/mario.md). The
# interpreter: $MARIO_PYTHON if set, else python3.13 on PATH (one that runs: a pyenv shim
# without 3.13 selected does not), else pyenv's 3.13.0. Stamped like setup.
MARIO_VENV := .venv-mario
MARIO_REQ_SHA := $(shell sha256sum requirements-mario.txt | cut -d' ' -f1)
MARIO_STAMP := $(MARIO_VENV)/.stamp-$(MARIO_REQ_SHA)
define MARIO_FIND_PYTHON
py="$${MARIO_PYTHON:-}"; \
if [[ -z $$py ]]; then \
	if command -v python3.13 >/dev/null 2>&1 && python3.13 -c '' >/dev/null 2>&1; then \
		py=python3.13; \
	elif command -v pyenv >/dev/null 2>&1; then \
		py="$$(PYENV_VERSION=3.13.0 pyenv which python3.13 2>/dev/null || true)"; \
	fi; \
fi; \
if [[ -n $$py ]] && ! "$$py" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 13))' \
		>/dev/null 2>&1; then \
	why="$$py is not a working Python 3.13"; py=; \
else \
	why='no Python 3.13: $$MARIO_PYTHON is unset, python3.13 is not on PATH (or does not run), and pyenv has no 3.13.0'; \
fi
endef

mario-setup: $(MARIO_STAMP)

$(MARIO_STAMP):
	@$(MARIO_FIND_PYTHON); \
	if [[ -z $$py ]]; then \
		echo "make mario-setup: $$why; install CPython 3.13 (e.g. pyenv install 3.13.0) or set MARIO_PYTHON=/path/to/python3.13" >&2; \
		exit 2; \
	fi; \
	if [[ -x $(MARIO_VENV)/bin/python ]] && ! $(MARIO_VENV)/bin/python -c \
			'import sys; sys.exit(sys.version_info[:2] != (3, 13))' >/dev/null 2>&1; then \
		echo "make mario-setup: $(MARIO_VENV) is not a Python 3.13 venv; remove it and run again" >&2; \
		exit 2; \
	fi; \
	test -x $(MARIO_VENV)/bin/python || "$$py" -m venv $(MARIO_VENV)
	$(MARIO_VENV)/bin/python -m pip install --quiet -r requirements-mario.txt 2>&1 \
		| { grep -v 'is ignored: it is neither a file nor a directory' || true; }
	rm -f $(MARIO_VENV)/.stamp-*
	touch $@

# `make test` runs the emulator tests where a Python 3.13 exists; elsewhere they skip (saying so).
mario-setup-if-possible:
	@$(MARIO_FIND_PYTHON); \
	if [[ -n $$py ]]; then $(MAKE) --no-print-directory mario-setup; \
	else echo "mario-setup skipped: $$why (the Mario emulator tests will skip)"; fi

# A symlink install needs a new build only when what colcon installs changes (package
# manifests, setup files, resources; a .py edit needs none): the stamp names their content, so
# a second `make build` (each `make test-fast`) skips colcon's ~8 s. `make clean` forgets it.
BUILD_INPUTS := $(sort $(wildcard src/*/package.xml src/*/setup.py src/*/setup.cfg \
	src/*/resource/*))
BUILD_SHA := $(shell sha256sum $(BUILD_INPUTS) ros2_ws/defaults.yaml | sha256sum | cut -c1-16)
BUILD_STAMP := ros2_ws/install/.stamp-$(BUILD_SHA)

build: setup $(BUILD_STAMP)

$(BUILD_STAMP): $(STAMP)
	cd ros2_ws && COLCON_DEFAULTS_FILE="$$PWD/defaults.yaml" \
		../$(WS_ENV) --venv-only colcon build $(COLCON_BUILD_ARGS)
	rm -f ros2_ws/install/.stamp-*
	touch $@

# The ROS graph on the embedded default parameters (src/idrrl_bringup/config/bringup.yaml):
# lockstep training, every episode recorded under bags/<run_id>/, learner output in runs/<run_id>/.
run: build
	$(WS_ENV) scripts/ros2-run.sh idrrl_bringup idrrl-bringup --runs-root runs --bags-root bags

# Training through the graph (src/idrrl_bringup/config/train-arm.yaml): greedy evaluations every
# 250 episodes in runs/<id>/evaluations.csv, the run ends when all 5 starts balance 60 s; then the
# learning curve (runs/<id>/learning.png) and the final checkpoint's balance time per start.
TRAIN_RUN_ID := train-$(shell date -u +%Y%m%dT%H%M%SZ)
train: build
	$(WS_ENV) scripts/ros2-run.sh idrrl_bringup idrrl-train \
		--params src/idrrl_bringup/config/train-arm.yaml --runs-root runs --bags-root bags \
		--run-id $(TRAIN_RUN_ID)

RUN ?=
evaluate: build
	@test -n "$(RUN)" || { echo 'make evaluate: give RUN=runs/<id> (or a checkpoint .npz)'; exit 2; }
	$(WS_ENV) scripts/ros2-run.sh idrrl_learner idrrl-evaluate $(RUN) --curve

reel: build
	@test -n "$(RUN)" || { echo 'make reel: give RUN=bags/<id> (a run, an episode bag or an .mcap)'; exit 2; }
	$(WS_ENV) scripts/ros2-run.sh reel_annotator reel $(RUN)

experiment: build
	$(WS_ENV) scripts/ros2-run.sh idrrl_learner idrrl-experiment main --quick --out results/main

test: export QT_QPA_PLATFORM ?= offscreen
# The full suite on pytest-xdist, one worker per core (WORKERS=0 for one process): each worker
# has its own ROS domain (conftest.py). 11 min 20 s on 2 cores under load 3, against ~19 min
# in one process on a quieter machine.
# --durations: the slowest tests, which set the suite's tail on two workers, in every CI log.
test: build mario-setup-if-possible
	$(WS_ENV) pytest -n $(WORKERS) --durations=15 $(wildcard src/*/test) tests $(PYTEST_ARGS)

# The unit lane (conftest.py, lane_of): every package's pure core, no rclpy, Qt or process
# graph. LANE=ros|gui|e2e|study runs another lane, e.g. `make test-fast LANE=ros`.
LANE ?= unit
# One pytest-xdist worker per core (the conftest gives each worker its own ROS domain).
WORKERS ?= auto
test-fast: export QT_QPA_PLATFORM ?= offscreen
# A quarter of the fuzz tests' examples in the dev loop (idrrl_common.testing.fuzz_examples);
# `make test` (CI) runs them all.
test-fast: export IDRRL_FUZZ_SCALE ?= 0.25
test-fast: build
	$(WS_ENV) pytest -q -n $(WORKERS) -m $(LANE) $(wildcard src/*/test) tests $(PYTEST_ARGS)

# The published peer bench/throughput.py measures the learner against (requirements-bench.txt):
# bench-only, so not in requirements.txt.
bench: build mario-setup-if-possible
	$(VENV)/bin/python -m pip install --quiet -r requirements-bench.txt 2>&1 \
		| { grep -v 'is ignored: it is neither a file nor a directory' || true; }
	@shopt -s nullglob; scripts=(bench/*.py); \
	if (( $${#scripts[@]} == 0 )); then echo 'make bench: no bench/*.py scripts'; fi; \
	for f in "$${scripts[@]}"; do echo "== $$f"; $(WS_ENV) python "$$f"; done

lint: setup
	$(WS_ENV) --venv-only ruff check .
	$(WS_ENV) --venv-only scripts/typecheck.sh

clean:
	rm -rf ros2_ws/build ros2_ws/install ros2_ws/log
