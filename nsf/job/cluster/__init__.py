"""Ray mode (the only modules importing Ray, with nsf.job.connection and nsf.job.metrics):
`actors` (the hub, worker and learner actors; HubProxy), `workers` (worker control),
`runtime` (run_ray, RayRuntime) and `attach` (attach_scene, detach_scene, live_stats)."""
