# Pose benchmark set 'occluded': the clean scenes with square occluders hiding 10% of each object's pixels.
# Unseen (test-stream) instances; fixed by seed. Written by `flowgrasp eval-pose --set occluded`
# on first use (or `flowgrasp datagen --config configs/test_occluded.yaml`).
out: data/test_occluded
num: 1250
seed: 2000
split: test
workers: 2
num_instances: 100
clutter_fraction: 0.0
occlusion_fraction: 1.0
occlusion_area: 0.1
depth_noise: false
views_per_scene: 1
