# One-command set-up: `make pick` runs the main job, `make test` runs the test suite.
# Both create .venv on first use (CPU torch first, so nothing pulls a CUDA build), with the
# optional Ray extra, so the tests cover --backend ray too.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: pick test browser-deps docs lint format bench model ship baselines results soak clean-venv

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -c "import torch" 2>/dev/null || $(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e ".[dev,ray]"
	touch $(STAMP)

pick: $(STAMP)
	$(PY) envs/run_pick.py $(ARGS)

# The browser tests drive Debian's chromium: installed here when missing (as root, the way
# CI does), otherwise the target stops and names the command. Deselecting them
# (ARGS="-m 'not browser'" or "... and not browser") needs no browser.
NEEDS_BROWSER := $(if $(findstring not browser,$(ARGS)),,browser-deps)

test: $(STAMP) $(NEEDS_BROWSER)
	$(PY) -m pytest $(ARGS)

browser-deps:
	@command -v chromium >/dev/null 2>&1 || { \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    echo "installing Debian's chromium for the browser tests"; \
	    DEBIAN_FRONTEND=noninteractive apt-get update -qq && \
	    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; \
	  else \
	    echo "the browser tests need Debian's chromium: run 'sudo apt-get install chromium'," \
	         "or deselect them with make test ARGS=\"-m 'not browser'\"" >&2; exit 1; \
	  fi; }
	@command -v chromium >/dev/null 2>&1 || { echo "chromium is still missing" >&2; exit 1; }

# The docs' example outputs, rerun by the commands they show (tests check they stay current).
docs: $(STAMP)
	$(PY) -m flowgrasp.doc_examples --write README.md

lint: $(STAMP)
	$(VENV)/bin/ruff check . && $(VENV)/bin/ruff format --check .

format: $(STAMP)
	$(VENV)/bin/ruff format . && $(VENV)/bin/ruff check --fix .

bench: $(STAMP)
	$(VENV)/bin/flowgrasp bench $(ARGS)

# The shipped default model from scratch: render the data (7-13 min for the 30k training and
# 2k validation objects; the first run also builds the instances' meshes), train 15k steps
# (44-50 min on one thread while other jobs shared the two cores), then ship it:
# runs/default/ is re-scored on the validation split and copied to perception/assets/,
# where `make pick` loads it from; last, fit the category head on the shipped encoder (a few
# minutes; it refuses any other).
model: $(STAMP)
	$(VENV)/bin/flowgrasp datagen --config configs/data_train.yaml --overwrite
	$(VENV)/bin/flowgrasp datagen --config configs/data_val.yaml --overwrite
	$(VENV)/bin/flowgrasp train --config configs/default.yaml
	$(MAKE) ship
	$(VENV)/bin/flowgrasp train-category

# Copy a finished run (RUN=runs/default) to perception/assets/default.* after checking it
# loads, finished its steps and scores >= 90 on 10deg5cm of the validation split.
RUN ?= runs/default
ship: $(STAMP)
	$(PY) -m flowgrasp.ship $(RUN)

# The learned baselines and the OT ablation, each with the shipped model's recipe and
# budget (same data, encoder, 15k steps): about 45 min each on two idle CPU cores, one after
# the other (~2.3 h); run side by side with --num-threads 1, the three take about 52 min.
baselines: $(STAMP)
	$(VENV)/bin/flowgrasp train --config configs/baseline_euclid_fm.yaml
	$(VENV)/bin/flowgrasp train --config configs/baseline_score_diffusion.yaml
	$(VENV)/bin/flowgrasp train --config configs/ablation_no_ot.yaml

# Published figures come from held-out seeds and instances (envs/heldout.py): the pose sets
# clean / clutter / occluded / noisy, and grasp episodes from seed 1,000,000 on. Tune on the
# dev_* sets and on seeds below that.
HELDOUT_SEED := 1000000

# Every figure of the README's results section (1.5-2.5 h on two CPU cores, the ICP columns the slowest, after
# `make model` has rendered the data and `make baselines` trained the comparisons).
BASELINES := euclid_fm=runs/baseline_euclid_fm score_diffusion=runs/baseline_score_diffusion
LEARNED := $(BASELINES) no_ot=runs/ablation_no_ot
results: $(STAMP)
	$(VENV)/bin/flowgrasp bench
	$(VENV)/bin/flowgrasp eval-pose --set clean --compare icp $(LEARNED) --candidates 10 30 100 --fusion-ablation --refine-ablation
	$(VENV)/bin/flowgrasp eval-pose --set clean --nocs-mug-convention --json runs/eval_pose/clean_nocs_mug.json
	$(VENV)/bin/flowgrasp eval-pose --set clean --checkpoint runs/baseline_score_diffusion --steps 50 --json runs/eval_pose/clean_score_diffusion_50steps.json
	for m in euclid_fm score_diffusion; do $(VENV)/bin/flowgrasp eval-pose --set clean --checkpoint runs/baseline_$$m --fusion-ablation --json runs/eval_pose/clean_fusion_$$m.json || exit 1; done
	for steps in 2 4; do $(VENV)/bin/flowgrasp eval-pose --set clean --compare $(BASELINES) --steps $$steps --json runs/eval_pose/clean_steps$$steps.json || exit 1; done
	$(VENV)/bin/flowgrasp eval-pose --set occluded --max-objects 500 --compare icp $(LEARNED) --candidates 10 30 100
	for set in clutter noisy packed pile; do $(VENV)/bin/flowgrasp eval-pose --set $$set --max-objects 500 --compare icp $(LEARNED) || exit 1; done
	for scene in single clutter packed pile; do $(VENV)/bin/flowgrasp eval-perception --scene $$scene --frames 100 --seed $(HELDOUT_SEED) || exit 1; done
	$(VENV)/bin/flowgrasp eval-category
	$(VENV)/bin/flowgrasp eval-grasp --scene single --episodes 100 --seed $(HELDOUT_SEED) --compare robust@iterative:rfm robust:rfm:oracle oracle:rfm robust:icp mean:rfm antipodal:none
	$(VENV)/bin/flowgrasp eval-grasp --scene clutter --episodes 20 --seed $(HELDOUT_SEED) --compare robust@iterative:rfm robust:rfm:oracle oracle:rfm mean:rfm antipodal:none
	$(VENV)/bin/flowgrasp eval-grasp --scene single --categories mug --grasp-kinds handle --episodes 100 --seed $(HELDOUT_SEED) --compare mean:rfm oracle:rfm --json runs/eval_grasp/mug_handle.json
	for scene in packed pile; do $(VENV)/bin/flowgrasp eval-grasp --scene $$scene --objects 5 --episodes 100 --seed $(HELDOUT_SEED) --compare robust@iterative:rfm mean:rfm robust+antipodal:rfm robust:rfm:oracle antipodal:none || exit 1; done

# The soak: 1000 seeded episodes of the real pipeline (3 single : 1 clutter of 2-4 objects)
# on 2 workers, 2 of them SIGKILLed mid-run; fails if any episode crashed (~30 min).
soak: $(STAMP)
	$(VENV)/bin/flowgrasp soak --episodes 1000 --kill-workers 2 $(ARGS)

clean-venv:
	rm -rf $(VENV)
