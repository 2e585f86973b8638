# Baseline: Euclidean flow matching (rotation as a point of R^9, straight-line paths from
# Gaussian noise, projected to SO(3) at the end) with the default recipe otherwise.
train_dirs: [data/train]
val_dir: data/val
out_dir: runs/baseline_euclid_fm
method: euclid_fm
steps: 15000
