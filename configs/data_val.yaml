# Validation split watched during training (and the category head's calibration: 2k objects,
# so that its fit half holds ~1k): unseen (test-stream) instances, scenes drawn
# from a seed no benchmark set uses.
out: data/val
num: 2000
seed: 1000
split: test
workers: 2
num_instances: 500
clutter_fraction: 0.5
occlusion_fraction: 0.2
depth_noise: true
