# Development pose set 'dev_occluded': the clean scenes with square occluders hiding 10% of each object's pixels; for tuning and
# ablations while developing (the published figures use 'occluded', test_occluded.yaml).
# Test-stream instances 0-99 (never trained on). Written by
# `flowgrasp eval-pose --set dev_occluded` on first use.
out: data/dev_occluded
num: 1250
seed: 2000
split: test
workers: 2
num_instances: 100
instance_offset: 0
clutter_fraction: 0.0
occlusion_fraction: 1.0
occlusion_area: 0.1
depth_noise: false
views_per_scene: 1
