# The release recipe: the paper's route on the ten real captures of ../shared/data/scenes (paths
# relative to this file's folder; sources and licences: their README, and the card of a model
# trained by it lists them) beside ten procedural scenes, the recipe table's mix (benchmarks/README
# "Recipe table": at equal steps the mix 16.6 / 17.6 % bad-2 on Motorcycle / Middlebury 2001-2006
# against 26.6 / 26.8 real-only and 17.5 / 18.9 procedural-only). As in that mix each half keeps
# its own recipe, as a scene group: the captures are added (`nsf scene add`: the kind read off
# their poses), fitted by the cpu NeRF preset for 1500 steps and rendered as configs/job-real.yaml
# renders (rows of 9 views, the photometric gate at 0.3, median disparities of 3-20 px at 224
# wide); the procedural scenes are fitted and rendered as configs/job-procedural.yaml's (ns-tiny's
# recipe: 3-28 px, no photometric gate). Ten of each and a scene-balanced sampler give the mix's
# 1:1. The NeRFs and the network train for a number of steps, not seconds (fit.max_seconds is
# a cap a loaded machine may reach), so the data and the model do not depend on the machine's
# load. The tiny RAFT-Stereo at 1/4 resolution (`tiny-quarter`) with the
# full NS loss, 6000 steps: the recipe of the shipped models/ns-tiny.pt (its card). In one process
# (`nsf run configs/job-release.yaml --local`) the twenty fits come first (not timed end to end;
# about 2-3 hours on 2 cores), then the 6000 steps (100 minutes on 2 partly loaded cores).
# Resumable: after any interruption, `nsf run
# configs/job-release.yaml --local --resume` continues from the newest checkpoint with the same
# buffer (an interrupted fit is resumed first), and the one-cycle lr goes on where it stopped.
# Sizes in pixels; crop is (height, width).
name: release
scenes: ["fern=../../shared/data/scenes/fern", "fox=../../shared/data/scenes/fox",
         "fountain-P11=../../shared/data/scenes/fountain-P11", "entry-P10=../../shared/data/scenes/entry-P10",
         "castle-P19=../../shared/data/scenes/castle-P19", "castle-P30=../../shared/data/scenes/castle-P30",
         "gold-cape=../../shared/data/scenes/gold-cape", "ultraman=../../shared/data/scenes/ultraman",
         "stitch=../../shared/data/scenes/stitch", "snow-miku=../../shared/data/scenes/snow-miku"]
groups:
  procedural:
    scenes: ["synth:demo-room:room", "synth:demo-objects:objects", "synth:demo-forward:forward",
             "synth:room-1:room:1", "synth:objects-1:objects:1", "synth:forward-1:forward:1",
             "synth:room-2:room:2", "synth:objects-2:objects:2", "synth:forward-2:forward:2",
             "synth:objects-3:objects:3"]
    # configs/job-procedural.yaml's fits (which stop at 150 s, ~1200-1600 steps) at a step count
    nerf:
      fit: {steps: 1200, max_seconds: 600.0, samples_per_batch: 32768}
      render: {samples: 64, render_samples: 128}
    triplets: {disparity_range: [3.0, 28.0], max_warp_ratio: 0.0, row_views: 3}
synth: {width: 320, height: 240, views: 24, seed: 0, supersample: 2}
nerf:
  preset: cpu
  fit: {steps: 1500, max_seconds: 900.0}
buffer:
  capacity: 480        # 24 triplets per scene
  height: 112
  width: 224
  min_fill: 12
  sampler: scene_balanced
  # 8 uses per triplet: rows make renders cheap enough (~4 triplets per CPU-second) that fresh
  # views cost the learner little
  samples_per_insert: 8.0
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
    disparity_range: [3.0, 20.0]
    min_ao_fraction: 0.3
    max_warp_ratio: 0.3
    row_views: 9
learner:
  preset: tiny
  model: tiny-quarter
  crop: [96, 192]
  steps: 6000         # the lr schedule spans them
  lr: 2.0e-3
  pct_start: 0.1      # warm up over a tenth of the budget
  seed: 0
  checkpoint_every: 300
  log_every: 10
  image_every: 500
  loss_row: I
  augment: {eraser_size: [12, 24]}
runtime:
  mode: local
  render_per_step: 0
  status_every: 60.0
