"""The streaming job: scene workers, replay buffer and learner wired together.

- `nsf.job.scenes.prepare_scenes(config, workspace)`: make/add/fit the job's scenes (idempotent).
- `nsf.job.preflight.check_job`: the job's settings checked in seconds, before any scene is made.
- `nsf.job.driver.drive`: the one job driver (train, stop, checkpoint, summary); both runtimes
  below run it, each over its own `Runtime` (how workers and the learner are placed and called).
- `nsf.job.parts`: the one builder of the parts (scene workers, the learner's `source.BufferSource`).
- `nsf.job.local.run_local(config, workspace, resume)`: one process, no Ray.
- `nsf.job.cluster`: Ray mode, `runtime.run_ray(config, workspace, resume)` and
  `attach.attach_scene`, `detach_scene`, `live_stats` (only `nsf.job.cluster`,
  `nsf.job.connection` and `nsf.job.metrics` import Ray).
- `nsf.job.connection.connect`: joining a Ray cluster, with one-line errors for a bad address or token.
- `nsf.job.hub.JobHub`: the job's buffer Coordinator (`coordinator`) plus its worker registry and
  learner figures.
- `nsf.job.progress` (status and summary lines), `nsf.job.stopping` (Ctrl-C / SIGTERM as a Stop).
"""
