# Pose benchmark set 'clutter': clutter of 2-6 objects (mutual occlusion), exact depth.
# Unseen (test-stream) instances; fixed by seed. Written by `flowgrasp eval-pose --set clutter`
# on first use (or `flowgrasp datagen --config configs/test_clutter.yaml`).
out: data/test_clutter
num: 1250
seed: 2001
split: test
workers: 2
num_instances: 100
clutter_fraction: 1.0
occlusion_fraction: 0.0
occlusion_area: 0.1
depth_noise: false
views_per_scene: 1
