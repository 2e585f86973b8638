# A tiny run for smoke tests and CI (perception.training.train.TrainConfig; flags override any
# field): a small network, 16 objects x 8 draws a step, 300 steps (well under a minute on one
# core). `torchrun --nproc_per_node 2 -m flowgrasp train --config configs/tiny.yaml` trains
# the same run on two processes (8 objects each); tests/perception/test_train_distributed.py
# holds its loss curve to one process's.
train_dirs: [data/train]
val_dir: data/val
out_dir: runs/tiny
method: rfm
steps: 300
batch_objects: 16
draws: 8
num_points: 128
encoder_dims: [32, 64]
field_hidden: 96
field_layers: 2
warmup_steps: 20
val_interval: 300
val_objects: 16
checkpoint_interval: 100
log_interval: 10
num_threads: 1
seed: 0
