# frtc developer commands. `make setup` once, then `make demo`, `make test`.
PYTHON ?= $(shell command -v python3.12 >/dev/null 2>&1 && python3.12 -c 'import sys' >/dev/null 2>&1 && echo python3.12 || ls /root/.pyenv/versions/3.12*/bin/python3.12 /usr/local/bin/python3.12 /usr/bin/python3.12 2>/dev/null | head -n1)
VENV := .venv
BIN := $(VENV)/bin
# the free space `make setup` needs: .venv is 6.2 GB and pip unpacks the wheels beside it
SETUP_FREE_KB ?= 8388608
export HF_HUB_OFFLINE := 1
export MUJOCO_GL ?= egl

.PHONY: setup test test-fast lint format typecheck bench demo demo-push demo-slide demo-relative demo-quick demo-full demo-sim demo-metaworld demo-metaworld-quick sample clean

setup:  ## create .venv with python3.12 and install frtc (editable, dev and metaworld extras)
	@test -n "$(PYTHON)" || { echo "python3.12 not found: install Python 3.12 (LeRobot 0.6.1 needs it)"; exit 2; }
	@avail=$$(df -Pk . | awk 'NR==2 {print $$4}'); test "$${avail:-0}" -ge $(SETUP_FREE_KB) || { echo "make setup needs about $$(($(SETUP_FREE_KB) / 1048576)) GB free on this disk for .venv and pip's unpacking (torch's CUDA build is ~3 GB); $$((avail / 1048576)) GB are free: free space, then run it again"; exit 2; }
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -e ".[dev,metaworld]"

test:  ## the whole suite: unit + integration + slow (what CI runs)
	$(BIN)/python -m pytest -q

test-fast:  ## unit tests only
	$(BIN)/python -m pytest -q -m "not integration and not slow"

lint:  ## ruff lint + format check, mypy on the packages
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

format:
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

bench:  ## benchmarks (never in CI): ratios against a same-process baseline
	$(BIN)/python -m benchmarks.run

demo:  ## the main job (push-slide scene): record -> convert -> policy -> misalignment -> cache -> adapter -> validate (about 30 min on 2 cores; reuses finished stages)
	$(BIN)/python -m frtc_train.demo --output outputs/demo

demo-full: demo  ## the same as demo

demo-push:  ## the same path on the push scene with absolute targets (the quasi-static control case)
	$(BIN)/python -m frtc_train.demo --scene push --output outputs/demo-push

demo-slide: demo  ## the same as demo (push-slide: a puck that slides on after a push, the steady operator; decision 55)

demo-relative:  ## the same path on push-relative: relative actions, the puck stops where it is let go (the default until decision 56)
	$(BIN)/python -m frtc_train.demo --scene push-relative --output outputs/demo-push-relative

demo-quick:  ## the whole FutureRTC path at toy size (a few minutes): record ... train ... validate
	$(BIN)/python -m frtc_train.demo --quick --output outputs/demo-quick

demo-metaworld:  ## the same path in MetaWorld push-v3 through LeRobot's env (scripted expert data; ~1 h on 2 cores; needs the metaworld extra)
	$(BIN)/python -m frtc_train.demo --env metaworld:push-v3 --output outputs/demo-metaworld

demo-metaworld-quick:  ## MetaWorld at toy size (a few minutes; CI's slow test runs it)
	$(BIN)/python -m frtc_train.demo --env metaworld:push-v3 --quick --output outputs/demo-metaworld-quick

demo-sim:  ## the simulated rig alone (under a minute): record 6 teleop episodes -> convert -> replay
	$(BIN)/python -m frtc_data.cli.sim_demo outputs/sim-demo --episodes 6

sample:  ## convert a synthetic teleop recording that frtc generates itself
	$(BIN)/python -m frtc_data.testing.sample outputs/sample

clean:
	rm -rf outputs .pytest_cache .mypy_cache .ruff_cache
