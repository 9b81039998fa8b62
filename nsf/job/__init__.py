"""The streaming job: scene workers, replay buffer and learner wired together.

- `nsf.job.scenes.prepare_scenes(config, workspace)`: make/add/fit the job's scenes (idempotent).
- `nsf.job.driver.drive`: the one job driver (train, stop, checkpoint, summary); both runtimes
  below run it, each over its own `Runtime` (how workers and the learner are placed and called).
- `nsf.job.local.run_local(config, workspace, resume)`: one process, no Ray.
- `nsf.job.cluster.run_ray(config, workspace, resume)`, `attach_scene`, `detach_scene`,
  `live_stats`: Ray mode (only `nsf.job.cluster`, `nsf.job.connection` and `nsf.job.metrics`
  import Ray).
- `nsf.job.connection.connect`: joining a Ray cluster, with one-line errors for a bad address or token.
- `nsf.job.hub.JobHub`: the job's buffer Coordinator (`buffer`) plus its worker registry and
  learner figures.
"""
