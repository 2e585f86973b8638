# Pose benchmark set 'clean': one object per scene, exact depth.
# Unseen (test-stream) instances; fixed by seed. Written by `flowgrasp eval-pose --set clean`
# on first use (or `flowgrasp datagen --config configs/test_clean.yaml`).
out: data/test_clean
num: 1250
seed: 2000
split: test
workers: 2
num_instances: 100
clutter_fraction: 0.0
occlusion_fraction: 0.0
occlusion_area: 0.1
depth_noise: false
views_per_scene: 1
