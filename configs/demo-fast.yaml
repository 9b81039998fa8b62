# `nsf demo --fast`: merged over configs/job-demo.yaml (not a job on its own). The smallest
# sizes and budgets that run every stage: a smoke run whose figures say nothing about the method.
scenes: ["synth:demo-room:room", "synth:demo-forward:forward"]
synth: {width: 160, height: 120, views: 8, supersample: 1}
nerf:
  preset: tiny
  fit: {steps: 60, max_seconds: 0.0}
buffer: {capacity: 32, height: 64, width: 128, min_fill: 4, samples_per_insert: 4.0, spi_error_margin: 16.0}
workers:
  triplets: {disparity_range: [2.0, 12.0], min_ao_fraction: 0.0}
learner:
  crop: [64, 128]
  lr: 4.0e-4           # the tiny preset's peak lr, for a run of few steps (benchmarks/README)
  checkpoint_every: 12
  log_every: 1
  image_every: 10
  augment: {eraser_size: [8, 16]}
runtime: {max_seconds: 24.0}
