# One-command set-up: the first target that needs the environment creates it.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl

.PHONY: demo test lint venv clean models reproduce reproduce-tiny

$(STAMP): pyproject.toml
	test -d $(VENV) || $(PY) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip
	# CPU build of torch (lies on this disk); an open range would pull a CUDA build of several GB.
	$(BIN)/pip install torch==2.13.0
	$(BIN)/pip install -e ".[all,dev,robot,ray]"
	# The robot extra drags in opencv-python (unused by the SDK), which overwrites the cv2/ of
	# the policy's opencv-python-headless: remove it and reinstall the headless files.
	$(BIN)/pip uninstall -y opencv-python
	$(BIN)/pip install --force-reinstall --no-deps \
		"opencv-python-headless==$$($(BIN)/python -c "import importlib.metadata as m; print(m.version('opencv-python-headless'))")"
	$(BIN)/python -c "import cv2, unitree_sdk2py"
	# The controller's compiled QP core (wbc/core/wbc_core.cpp, about two minutes).
	$(BIN)/python -m wbc.core
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/python -m legs_f2f.sim carrot_handover

test: $(STAMP)
	$(BIN)/python -m pytest

lint: $(STAMP)
	$(BIN)/ruff check . && $(BIN)/ruff format --check .

models: $(STAMP)
	$(BIN)/python -m legs_f2f.models.build

# The paper's study (legs_f2f.reproduce): every stage, or one with `make reproduce-STAGE`
# (collect, flow, train, eval, page); each skips what is done with the same inputs.
STUDY ?= runs/study
SCENES ?= carrot_handover,tape_measure_hold,hammer_handover,pullback_car,moving_banana,rolling_bottle
WORKERS ?= 1
NPROC ?= 1
REPRODUCE = $(BIN)/python -m legs_f2f.reproduce --scene $(SCENES) --out $(STUDY) \
	--workers $(WORKERS) --nproc $(NPROC)

reproduce: $(STAMP)
	$(REPRODUCE)

reproduce-collect reproduce-flow reproduce-train reproduce-eval reproduce-page: reproduce-%: $(STAMP)
	$(REPRODUCE) --stages $*

# The same pipeline at the tiny settings (seconds per stage): a plumbing check.
reproduce-tiny: $(STAMP)
	$(BIN)/python -m legs_f2f.reproduce --scene $(SCENES) --out runs/tiny --tiny

clean:
	rm -rf $(VENV) out
