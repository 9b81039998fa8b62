# Tests: a small tensorial (VM) NeRF that fits a small procedural scene in seconds on CPU.
preset: tiny
encoder: {kind: tensorf, resolution: 96, components: 8, vm: true}
field: {hidden: 32, geo_features: 15, color_hidden: 32, dir_frequencies: 0}
occupancy: {enabled: true, resolution: 48, threshold: 0.01, update_every: 8, warmup_steps: 32, ema: 0.9, cells_per_update: 0.25}
render: {bound: 1.1, samples: 192, contraction: false, background: color, chunk: 8192}
fit: {steps: 400, batch_rays: 512, samples_per_batch: 32768, max_batch_rays: 4096, lr: 0.02, mlp_lr: 0.005,
      lr_decay: 0.1, loss: l2, heldout_every: 8, eval_every: 0, log_every: 25, seed: 0}
