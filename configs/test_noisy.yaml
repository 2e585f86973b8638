# Pose benchmark set 'noisy': the clean scenes with the depth noise model.
# Unseen (test-stream) instances; fixed by seed. Written by `flowgrasp eval-pose --set noisy`
# on first use (or `flowgrasp datagen --config configs/test_noisy.yaml`).
out: data/test_noisy
num: 1250
seed: 2000
split: test
workers: 2
num_instances: 100
clutter_fraction: 0.0
occlusion_fraction: 0.0
occlusion_area: 0.1
depth_noise: true
views_per_scene: 1
