# CPU training of the `tiny` RAFT-Stereo (tests, laptops, `nsf demo`): 256x128 crops, batch 2,
# 8 GRU iterations, the full NS loss (row I of the paper's Tab. 1). Buffer samples should be at
# least 256x128; larger samples are scaled by the augmentation and cropped.
model: tiny
iters: 8
batch_size: 2
crop: [128, 256]
lr: 0.0004
weight_decay: 0.00001
pct_start: 0.01
grad_clip: 1.0
steps: 2000
checkpoint_every: 250
keep_checkpoints: 3
log_every: 10
image_every: 100
validate_every: 0
validation: null
validation_iters: 12
device: auto
amp: true
seed: 0
# the full NS loss (row I) is the LossConfig default; `--set loss_row=C` picks an ablation row
loss_row: null
augment:
  # the authors' recipe, with the eraser scaled to the small crop (50-100 px at 768x384)
  eraser_size: [16, 32]
