# Baseline: GenPose-style score-based diffusion (VE-SDE, noise-prediction score matching,
# probability-flow ODE sampling, likelihood ranking) with the default recipe otherwise.
train_dirs: [data/train]
val_dir: data/val
out_dir: runs/baseline_score_diffusion
method: score_diffusion
steps: 15000
