# The recipe of the shipped model ns-tiny (models/README.md; until the real-capture recipe of
# configs/job-release.yaml it was that file, named release): six procedural scenes (each layout
# with two seeds) for 50 minutes of training, with the tiny network at 1/4 resolution
# (`tiny-quarter`). Resumable: after any interruption, `nsf run configs/job-procedural.yaml --local
# --resume` continues from the newest checkpoint with the same buffer, and the time budget
# (runtime.max_seconds, summed step time) and its one-cycle lr go on where they stopped. Sizes in
# pixels; crop is (height, width). Scenes are made with exact poses and fitted on first use (cpu
# NeRF preset). The procedural data of the recipe table (benchmarks/README "Recipe table").
name: procedural
scenes: ["synth:demo-room:room", "synth:demo-objects:objects", "synth:demo-forward:forward",
         "synth:room-1:room:1", "synth:objects-1:objects:1", "synth:forward-1:forward:1"]
synth: {width: 320, height: 240, views: 24, seed: 0, supersample: 2}
nerf:
  preset: cpu
  fit: {steps: 3000, max_seconds: 150.0, samples_per_batch: 32768}
  render: {samples: 64, render_samples: 128}
buffer:
  capacity: 480
  height: 112
  width: 224
  min_fill: 12
  sampler: scene_balanced
  # 32 uses per triplet: a CPU NeRF triplet costs seconds and, in one process, every render is
  # time the learner does not train; 6 scenes x 80 triplets keep the mix wide
  samples_per_insert: 32.0
  spi_error_margin: 128.0
  lease_seconds: 120.0
  snapshot_seconds: 30.0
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
  model: tiny-quarter
  crop: [96, 192]
  steps: 1000000      # a cap: runtime.max_seconds ends the run and its lr schedule spans that
  lr: 2.0e-3
  pct_start: 0.1      # warm up over a tenth of the budget, as the demo
  seed: 0
  checkpoint_every: 300
  log_every: 10
  image_every: 500
  loss_row: I
  augment: {eraser_size: [12, 24]}
runtime:
  mode: local
  render_per_step: 0
  max_seconds: 3000.0
  status_every: 60.0
