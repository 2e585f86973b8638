# Ablation: the default recipe without the symmetry-aware OT pairing of the targets.
train_dirs: [data/train]
val_dir: data/val
out_dir: runs/ablation_no_ot
steps: 15000
ot_pairing: false
