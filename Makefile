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

.PHONY: help setup build run train evaluate reel experiment test test-fast bench lint clean

help:
	@echo 'make setup  create .venv ($(PYTHON)) and install requirements.txt (once per content)'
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
	@echo 'make bench  setup + build, then every bench/*.py'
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

build: setup
	cd ros2_ws && COLCON_DEFAULTS_FILE="$$PWD/defaults.yaml" \
		../$(WS_ENV) --venv-only colcon build $(COLCON_BUILD_ARGS)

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
test: build
	$(WS_ENV) pytest $(wildcard src/*/test) tests $(PYTEST_ARGS)

# The unit lane (conftest.py, lane_of): every package's pure core, no rclpy, Qt or process
# graph. LANE=ros|gui|e2e|study runs another lane, e.g. `make test-fast LANE=ros`.
LANE ?= unit
# One pytest-xdist worker per core (the conftest gives each worker its own ROS domain).
WORKERS ?= auto
test-fast: export QT_QPA_PLATFORM ?= offscreen
test-fast: build
	$(WS_ENV) pytest -q -n $(WORKERS) -m $(LANE) $(wildcard src/*/test) tests $(PYTEST_ARGS)

bench: build
	@shopt -s nullglob; scripts=(bench/*.py); \
	if (( $${#scripts[@]} == 0 )); then echo 'make bench: no bench/*.py scripts'; fi; \
	for f in "$${scripts[@]}"; do echo "== $$f"; $(WS_ENV) python "$$f"; done

lint: setup
	$(WS_ENV) --venv-only ruff check .
	$(WS_ENV) --venv-only scripts/typecheck.sh

clean:
	rm -rf ros2_ws/build ros2_ws/install ros2_ws/log
