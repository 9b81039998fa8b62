# The demo's training stage as a job file: three procedural scenes (made and fitted with the cpu
# NeRF preset on first use), the tiny RAFT-Stereo with the full NS loss (row I), bounded by
# minutes (runtime.max_seconds; the learner's steps set its lr schedule). Sizes in pixels.
# `nsf run configs/job-demo.yaml --local` on a laptop; without --local on Ray (one worker per
# scene rendering concurrently with the learner).
name: demo
scenes: ["synth:demo-room:room", "synth:demo-objects:objects", "synth:demo-forward:forward"]
synth: {width: 320, height: 240, views: 12, seed: 0}
nerf:
  preset: cpu
  fit: {steps: 800}
  render: {samples: 128, render_samples: 128}
buffer:
  capacity: 160
  height: 112
  width: 224
  min_fill: 6
  sampler: scene_balanced
  samples_per_insert: 16.0
  spi_error_margin: 64.0
  lease_seconds: 120.0
  snapshot_seconds: 10.0
workers:
  per_scene: 1
  num_cpus: 1.0
  renderer: nerf
  triplets:
    preset: default
    disparity_range: [3.0, 28.0]
    min_ao_fraction: 0.3
learner:
  preset: tiny
  crop: [96, 192]
  steps: 540
  checkpoint_every: 135
  log_every: 5
  image_every: 54
  loss_row: I
  augment: {eraser_size: [12, 24]}
runtime:
  mode: ray
  render_per_step: 1
  max_seconds: 540.0
  status_every: 30.0
