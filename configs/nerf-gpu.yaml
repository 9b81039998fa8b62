# GPU, Instant-NGP-like: multi-resolution hash grid, contracted unbounded space, big sample batches.
preset: gpu
encoder: {kind: hash, levels: 16, features_per_level: 2, log2_table_size: 19, base_resolution: 16, finest_resolution: 2048}
mlp: {hidden: 64, geo_features: 15, color_hidden: 64, dir_frequencies: 4, density_bias: -1.0}
occupancy: {enabled: true, resolution: 128, threshold: 0.005, update_every: 16, warmup_steps: 256, ema: 0.95, cells_per_update: 0.25}
render: {bound: 1.0, samples: 512, render_samples: 1024, contraction: true, unbounded_far: 1000.0, background: random, chunk: 65536}
fit: {steps: 20000, batch_rays: 4096, samples_per_batch: 262144, max_batch_rays: 65536, lr: 0.01, mlp_lr: 0.01,
      lr_decay: 0.1, loss: huber, huber_delta: 0.1, distortion: 0.002, distortion_from: 0.5, heldout_every: 8, eval_every: 2000, log_every: 100, seed: 0}
