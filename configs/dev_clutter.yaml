# Development pose set 'dev_clutter': clutter of 2-6 objects (mutual occlusion), exact depth; for tuning and
# ablations while developing (the published figures use 'clutter', test_clutter.yaml).
# Test-stream instances 0-99 (never trained on). Written by
# `flowgrasp eval-pose --set dev_clutter` on first use.
out: data/dev_clutter
num: 1250
seed: 2001
split: test
workers: 2
num_instances: 100
instance_offset: 0
clutter_fraction: 1.0
occlusion_fraction: 0.0
occlusion_area: 0.1
depth_noise: false
views_per_scene: 1
