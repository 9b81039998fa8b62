# Smoke-test job: two procedural scenes made and fitted with the tiny NeRF preset on first use,
# a 64-slot buffer of 96x64 samples, a few hundred steps of the tiny RAFT-Stereo with the full
# NS loss. `nsf run configs/job-tiny.yaml --local` runs it in one process (no Ray);
# `--address HOST:PORT` on a Ray cluster. Sizes in pixels.
name: tiny
scenes: ["synth:tiny-room:room", "synth:tiny-forward:forward"]
synth: {width: 128, height: 96, views: 12, seed: 0}
nerf:
  preset: tiny
buffer:
  capacity: 64
  height: 64
  width: 96
  min_fill: 8
  sampler: scene_balanced
  samples_per_insert: 2.0
  spi_error_margin: 16.0
  lease_seconds: 60.0
  snapshot_seconds: 5.0
workers:
  per_scene: 1
  num_cpus: 0.5
  renderer: nerf
  triplets:
    preset: default
    disparity_range: [2.0, 16.0]
    min_ao_fraction: 0.3
learner:
  preset: tiny
  crop: [64, 96]
  steps: 300
  checkpoint_every: 50
  log_every: 10
  image_every: 100
  loss_row: I
  augment: {eraser_size: [8, 16]}
runtime:
  mode: ray
  render_per_step: 1
  learner_num_cpus: 1.0
  status_every: 10.0
