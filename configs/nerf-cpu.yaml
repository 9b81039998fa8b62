# CPU, minutes per scene: a tensorial (VM) NeRF for the demo's procedural scenes and small captures.
# render bound/contraction/background and the grid auto: from the scene's capture kind
# (factory/nerf/space_model.py): real captures 256 cells across (a forward capture's grown from 64
# at 20, 40 and 60 % of the budget, with a black background), procedural scenes 128 from the start;
# the distortion loss's weight too (0.05 for inward captures, else 0.01), and the sparse-point
# depth loss's (0.1 for inward captures, else off) and the per-image exposure (inward captures only).
preset: cpu
encoder: {kind: tensorf, resolution: auto, components: 12, vm: true}
mlp: {hidden: 48, geo_features: 15, color_hidden: 48, dir_frequencies: 2, density_bias: -1.0}
occupancy: {enabled: true, resolution: 64, threshold: 0.005, update_every: 16, warmup_steps: 64, ema: 0.9, cells_per_update: 0.25}
render: {bound: auto, samples: 96, render_samples: 0, contraction: auto, background: auto, chunk: 8192}
fit: {steps: 1500, batch_rays: 1024, samples_per_batch: 98304, max_batch_rays: 8192, lr: 0.1, mlp_lr: 0.01,
      lr_decay: 0.1, loss: l2, distortion: auto, distortion_from: 0.5, tv: 0.1, depth: auto, exposure: auto, grow_from: auto, grow_at: [0.2, 0.4, 0.6],
      heldout_every: 8, eval_every: 0, log_every: 25, seed: 0}
