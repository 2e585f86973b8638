# Training split of the default model: 24k objects from 500 train instances per category,
# half clutter, a fifth of the views with square occluders, depth noise on.
out: data/train
num: 24000
seed: 0
split: train
workers: 2
num_instances: 500
clutter_fraction: 0.5
occlusion_fraction: 0.2
depth_noise: true
