# The streaming job on the ten real captures of ../shared/data/scenes (the paths below are
# relative to this file's folder, as `nsf run` reads them from any folder): fern (LLFF,
# forward-facing), fox (video frames with transforms.json), four Strecha scenes with their
# ground-truth cameras, and four object captures (gold-cape, ultraman, stitch, snow-miku; their
# licences: ../shared/data/scenes/README.md). Each is added (`nsf scene add`: the capture kind is
# read off its poses) and fitted (cpu preset; the space model follows the kind) on first use, then
# rendered into one buffer for the tiny RAFT-Stereo with the full NS loss. `nsf run
# configs/job-real.yaml --local` in one process; without --local on Ray (one scene worker per
# capture). Sizes in pixels; crop is (height, width).
name: real
scenes: ["fern=../../shared/data/scenes/fern", "fox=../../shared/data/scenes/fox",
         "fountain-P11=../../shared/data/scenes/fountain-P11", "entry-P10=../../shared/data/scenes/entry-P10",
         "castle-P19=../../shared/data/scenes/castle-P19", "castle-P30=../../shared/data/scenes/castle-P30",
         "gold-cape=../../shared/data/scenes/gold-cape", "ultraman=../../shared/data/scenes/ultraman",
         "stitch=../../shared/data/scenes/stitch", "snow-miku=../../shared/data/scenes/snow-miku"]
nerf:                  # as benchmarks/nerf.py --real fits them: the cpu preset for 5 minutes each
  preset: cpu
  fit: {steps: 100000, max_seconds: 300.0}
buffer:
  capacity: 480        # 48 triplets per capture
  height: 112
  width: 224
  min_fill: 12
  sampler: scene_balanced
  samples_per_insert: 16.0
  spi_error_margin: 64.0
  lease_seconds: 300.0
  snapshot_seconds: 30.0
workers:
  per_scene: 1
  num_cpus: 1.0
  renderer: nerf
  seed: 0
  triplets:
    preset: default
    disparity_range: [3.0, 20.0]   # median disparities in px at 224 wide (why not the demo's 3-28: benchmarks/README)
    min_ao_fraction: 0.3
    max_warp_ratio: 0.3      # the photometric gate: a label its own side views do not explain is rejected
    row_views: 9             # a row of 9 views cut into up to 7 triplets: ~2x triplets per CPU-second (benchmarks/README "Triplet rows")
learner:              # the demo's learner (configs/job-demo.yaml)
  preset: tiny
  model: tiny-quarter
  crop: [96, 192]
  steps: 100000        # a cap: runtime.max_seconds ends the run and its lr schedule spans that
  lr: 2.0e-3
  pct_start: 0.1
  seed: 0
  checkpoint_every: 180
  log_every: 10
  image_every: 200
  loss_row: I
  augment: {eraser_size: [12, 24]}
runtime:
  mode: local
  render_per_step: 0
  max_seconds: 1800.0
  status_every: 60.0
