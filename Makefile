# One-command set-up: `make pick` runs the main job, `make test` runs the test suite.
# Both create .venv on first use (CPU torch first, so nothing pulls a CUDA build).
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: pick test lint format bench model baselines results clean-venv

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -c "import torch" 2>/dev/null || $(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e ".[dev]"
	touch $(STAMP)

pick: $(STAMP)
	$(PY) envs/run_pick.py $(ARGS)

test: $(STAMP)
	$(PY) -m pytest $(ARGS)

lint: $(STAMP)
	$(VENV)/bin/ruff check . && $(VENV)/bin/ruff format --check .

format: $(STAMP)
	$(VENV)/bin/ruff format . && $(VENV)/bin/ruff check --fix .

bench: $(STAMP)
	$(VENV)/bin/flowgrasp bench $(ARGS)

# The shipped default model from scratch: render the data, then train (about an hour on
# two CPU cores); the result lands in runs/default/, copy it to perception/assets/ to ship.
model: $(STAMP)
	$(VENV)/bin/flowgrasp datagen --config configs/data_train.yaml --overwrite
	$(VENV)/bin/flowgrasp datagen --config configs/data_val.yaml --overwrite
	$(VENV)/bin/flowgrasp train --config configs/default.yaml

# The learned baselines and the OT ablation, each with the shipped model's recipe and
# budget (same data, encoder, 15k steps; about 45 min each on two CPU cores).
baselines: $(STAMP)
	$(VENV)/bin/flowgrasp train --config configs/baseline_euclid_fm.yaml
	$(VENV)/bin/flowgrasp train --config configs/baseline_score_diffusion.yaml
	$(VENV)/bin/flowgrasp train --config configs/ablation_no_ot.yaml

# Every figure of the README's results section (about an hour on two CPU cores, after
# `make model` has rendered the data and `make baselines` trained the comparisons).
BASELINES := euclid_fm=runs/baseline_euclid_fm score_diffusion=runs/baseline_score_diffusion
LEARNED := $(BASELINES) no_ot=runs/ablation_no_ot
results: $(STAMP)
	$(VENV)/bin/flowgrasp bench
	$(VENV)/bin/flowgrasp eval-pose --set clean --compare icp $(LEARNED) --candidates 10 30 100 --fusion-ablation
	$(VENV)/bin/flowgrasp eval-pose --set clean --checkpoint runs/baseline_score_diffusion --steps 50 --json runs/eval_pose/clean_score_diffusion_50steps.json
	for m in euclid_fm score_diffusion; do $(VENV)/bin/flowgrasp eval-pose --set clean --checkpoint runs/baseline_$$m --fusion-ablation --json runs/eval_pose/clean_fusion_$$m.json || exit 1; done
	for steps in 2 4; do $(VENV)/bin/flowgrasp eval-pose --set clean --compare $(BASELINES) --steps $$steps --json runs/eval_pose/clean_steps$$steps.json || exit 1; done
	$(VENV)/bin/flowgrasp eval-pose --set occluded --max-objects 500 --compare icp $(LEARNED) --candidates 10 30 100
	for set in clutter noisy; do $(VENV)/bin/flowgrasp eval-pose --set $$set --max-objects 500 --compare icp $(LEARNED) || exit 1; done
	$(VENV)/bin/flowgrasp eval-grasp --scene single --episodes 50 --compare mean:rfm oracle:rfm robust:icp
	$(VENV)/bin/flowgrasp eval-grasp --scene clutter --episodes 10 --compare mean:rfm oracle:rfm

clean-venv:
	rm -rf $(VENV)
