# Tests: a small tensorial (VM) NeRF for small procedural scenes on a CPU.
# render bound/contraction/background auto: from the scene's capture kind (factory/nerf/space_model.py).
preset: tiny
encoder: {kind: tensorf, resolution: 96, components: 8, vm: true}
mlp: {hidden: 32, geo_features: 15, color_hidden: 32, dir_frequencies: 0, density_bias: -1.0}
occupancy: {enabled: true, resolution: 48, threshold: 0.005, update_every: 8, warmup_steps: 64, ema: 0.9, cells_per_update: 0.25}
render: {bound: auto, samples: 64, render_samples: 256, contraction: auto, background: auto, chunk: 8192}
fit: {steps: 600, batch_rays: 1024, samples_per_batch: 65536, max_batch_rays: 4096, lr: 0.1, mlp_lr: 0.01,
      lr_decay: 0.1, loss: l2, distortion: 0.01, distortion_from: 0.5, tv: 0.1, heldout_every: 8, eval_every: 0, log_every: 25, seed: 0}
