# The shipped model's recipe (perception.training.train.TrainConfig; flags override any field).
# PointNet 3-64-128-256 + 3x512 velocity field, 64 objects x 16 draws a step, AdamW 1e-3 with
# warm-up, a constant phase and a cosine decay over the last 30%, EMA 0.999, metric-scale
# input. A step costs ~0.14 s of CPU on one thread (15k steps: ~35 min). Two threads are
# faster on an idle machine but far slower when other jobs hold the cores: then pass
# --num-threads 1.
train_dirs: [data/train]
val_dir: data/val
out_dir: runs/default
method: rfm
steps: 15000
batch_objects: 64
draws: 16
num_points: 512
lr: 0.001
weight_decay: 0.0001
warmup_steps: 500
decay_fraction: 0.3
ema_decay: 0.999
ot_pairing: true
late_bias: 0.0
translation_weight: 1.0
scale_weight: 1.0
scale_rotation_noise_deg: 10.0
encoder_dims: [64, 128, 256]
field_hidden: 512
field_layers: 3
metric_scale: 0.1
prior_sigma: 1.0
seed: 0
num_threads: 2
val_interval: 2000
val_objects: 96
checkpoint_interval: 1000
