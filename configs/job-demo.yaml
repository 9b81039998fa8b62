# `nsf demo`'s training stage, and the one source of its settings: the demo loads this file and
# changes only what its command line asks (--minutes: runtime.max_seconds; --fast: merges
# configs/demo-fast.yaml over it; --set KEY=VALUE). Three procedural scenes (the demo poses their
# images by SfM; `nsf run` makes them with exact poses), NeRFs of the cpu preset with fewer
# samples per ray (faster triplets on a CPU), the tiny RAFT-Stereo at 1/4 resolution
# (`tiny-quarter`) with the full NS loss (row I), for runtime.max_seconds of training (the
# one-cycle lr spans that budget, so the run anneals on any machine's speed). Sizes in pixels; crop is (height, width).
# `nsf run configs/job-demo.yaml --local` runs the same job on its own.
name: demo
scenes: ["synth:demo-room:room", "synth:demo-objects:objects", "synth:demo-forward:forward"]
synth: {width: 320, height: 240, views: 24, seed: 0, supersample: 2}
nerf:
  preset: cpu
  fit: {steps: 3000, max_seconds: 150.0, samples_per_batch: 32768}
  render: {samples: 64, render_samples: 128}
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
  seed: 0
  triplets:
    preset: default
    disparity_range: [3.0, 28.0]
    min_ao_fraction: 0.3
learner:
  preset: tiny
  model: tiny-quarter  # the tiny network at 1/4 resolution (why, with crop and pct_start: benchmarks/README)
  crop: [96, 192]
  steps: 100000        # a cap: runtime.max_seconds ends the run and its lr schedule spans that
  lr: 2.0e-3           # the peak of the one-cycle lr (the preset's: 4e-4)
  pct_start: 0.1       # warm up over a tenth of the budget
  seed: 0
  checkpoint_every: 180
  log_every: 3
  image_every: 72
  loss_row: I
  augment: {eraser_size: [12, 24]}
runtime:
  mode: local
  # render only when the rate limiter has no sample to give (a CPU NeRF triplet costs seconds,
  # a tiny learner step a fraction of one), so the learner trains at samples_per_insert uses
  # per triplet instead of waiting on every render
  render_per_step: 0
  max_seconds: 720.0
  status_every: 30.0
