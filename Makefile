# Two commands on a fresh machine:
#   make run    - the main job with built-in defaults: `stagegym bench`, the quick benchmark grid
#   make test   - the test suite
# Both create or refresh .venv when pyproject.toml changed, and are quick when nothing did.

PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
# torch is installed first and pinned to the CPU build (a plain `pip install stable-baselines3`
# would pull a multi-GB CUDA build). Where this exact wheel is not at hand, give pip the CPU wheel
# index of PyTorch through PIP_EXTRA_INDEX_URL.
TORCH_SPEC ?= torch==2.13.0
PYTEST_ARGS ?= -n 2

.PHONY: run demo test test-fast speed clean

$(VENV)/.stamp: pyproject.toml Makefile
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -c "import torch" 2>/dev/null || $(BIN)/python -m pip install -q "$(TORCH_SPEC)"
	$(BIN)/python -m pip install -q -e ".[dev]"
	touch $@

run: $(VENV)/.stamp
	$(BIN)/stagegym bench

# each task's scripted expert, with videos in out/
demo: $(VENV)/.stamp
	@mkdir -p out
	$(BIN)/stagegym envs
	$(BIN)/stagegym play stagegym/Tetris-v0 --expert --seed 0 --video out/tetris.mp4
	$(BIN)/stagegym play stagegym/KitAssembly-v0 --expert --seed 0 --video out/kit_assembly.mp4
	$(BIN)/stagegym play stagegym/PushBall-v0 --expert --seed 0 --video out/push_ball.mp4
	$(BIN)/stagegym play stagegym/PileLoading-v0 --expert --seed 0 --season winter --video out/pile_loading.mp4
	$(BIN)/stagegym play stagegym/ClothFold-v0 --expert --seed 0 --cloth untrained --video out/cloth_fold.mp4

test: $(VENV)/.stamp
	$(BIN)/python -m pytest $(PYTEST_ARGS)

# everything but the tests marked slow (100-seed expert sweeps)
test-fast: $(VENV)/.stamp
	$(BIN)/python -m pytest $(PYTEST_ARGS) -m "not slow"

speed: $(VENV)/.stamp
	$(BIN)/python benchmarks/env_speed.py

clean:
	rm -rf $(VENV) out .pytest_cache
