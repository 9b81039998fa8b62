# The paper's RAFT-Stereo training (Sec. 4.1): AdamW lr 2e-4,
# wd 1e-5, OneCycle (pct_start 0.01, linear), grad clip 1.0, batch 2, 768x384 crops, 22 GRU
# iterations, frozen BatchNorm, 200k steps from scratch, the full NS loss (row I of Tab. 1:
# gamma_disp 1, gamma_3rho 0.1, AO threshold 0.5, eta = AO). Needs a GPU.
model: raft-stereo
iters: 22
batch_size: 2
crop: [384, 768]
lr: 0.0002
weight_decay: 0.00001
pct_start: 0.01
grad_clip: 1.0
steps: 200000
checkpoint_every: 5000
keep_checkpoints: 3
log_every: 100
image_every: 1000
# e.g. validation: middlebury:/data/MiddEval3 with validate_every: 10000 to log bad-2 over time
validate_every: 0
validation: null
validation_iters: 32
device: auto
amp: true
seed: 0
loss:
  photometric: triplet
  proxy: nerf
  eta: ao
  confidence: ao          # the label confidence eta uses: "warp" / "ao-warp" judge labels by the triplet
  complement: true
  automask: true
  gamma_3rho: 0.1
  gamma_disp: 1.0
  confidence_threshold: 0.5
  beta: 0.85
  ssim_window: 7
  max_disparity: 512.0
  sequence_gamma: 0.9
  sequence: raft          # "halving" (1/2^i) for PSMNet and CFNet
augment:
  enabled: true
  scale_min: -0.2
  scale_max: 0.5
  stretch_prob: 0.8
  max_stretch: 0.2
  hflip_prob: 0.5
  vflip_prob: 0.1
  y_jitter: 2.0
  rotate_prob: 0.5
  rotate_deg: 0.1
  eraser_prob: 0.5
  eraser_size: [50, 100]
  eraser_max_count: 2
  brightness: 0.4
  contrast: 0.4
  saturation: [0.6, 1.4]
  hue: 0.15915494309189535
  asymmetric_prob: 0.2
  gray_prob: 0.1
