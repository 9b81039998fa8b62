"""Ray metrics (Prometheus, via each node's metrics agent) of a running job, fed from
JobHub.job_stats(): buffer fill, per-scene shares, insert/sample rates, samples per insert,
workers alive/restarted, learner steps, steps/s, loss and data-wait fraction. Names start
with ``nsf_``; per-scene figures carry a ``scene`` tag.
"""
from __future__ import annotations

from ray.util.metrics import Counter, Gauge


class JobMetrics:
    def __init__(self, job: str) -> None:
        tags = ("job",)
        self.tags = {"job": job}
        self.gauges = {name: Gauge(f"nsf_{name}", description, tag_keys=tags) for name, description in [
            ("buffer_fill", "ready slots / capacity"),
            ("buffer_ready", "ready slots"),
            ("buffer_insert_rate", "inserts per second"),
            ("buffer_sample_rate", "sampled items per second"),
            ("buffer_samples_per_insert", "sampled items per insert since the start"),
            ("workers_alive", "scene workers alive"),
            ("worker_restarts", "scene worker restarts so far"),
            ("learner_steps", "learner steps done"),
            ("learner_steps_per_s", "learner steps per second"),
            ("learner_loss", "mean NS loss over the last steps"),
            ("learner_data_wait_fraction", "fraction of learner step time spent waiting for a batch"),
        ]}
        self.share = Gauge("nsf_scene_share", "a scene's share of the ready slots", tag_keys=tags + ("scene",))
        self.inserts = Counter("nsf_buffer_inserts", "samples committed", tag_keys=tags)
        self.steps = Counter("nsf_learner_steps_total", "learner steps", tag_keys=tags)
        self._inserts = 0
        self._steps = 0

    def update(self, stats: dict) -> None:
        learner = stats.get("learner") or {}
        workers = stats.get("workers") or {}
        values = {"buffer_fill": stats["fill"], "buffer_ready": stats["ready"],
                  "buffer_insert_rate": stats["insert_rate"], "buffer_sample_rate": stats["sample_rate"],
                  "buffer_samples_per_insert": stats["samples_per_insert"],
                  "workers_alive": workers.get("alive", 0), "worker_restarts": workers.get("restarts", 0),
                  "learner_steps": learner.get("steps", 0), "learner_steps_per_s": learner.get("steps_per_s"),
                  "learner_loss": learner.get("loss_mean"),
                  "learner_data_wait_fraction": learner.get("data_wait_fraction")}
        for name, value in values.items():
            self.gauges[name].set(value, tags=self.tags)
        for scene, s in stats["scenes"].items():
            self.share.set(s["share"], tags=dict(self.tags, scene=scene))
        inserts, steps = int(stats["inserts"]), int(learner.get("steps", 0))
        if inserts > self._inserts:
            self.inserts.inc(inserts - self._inserts, tags=self.tags)
        if steps > self._steps:
            self.steps.inc(steps - self._steps, tags=self.tags)
        self._inserts, self._steps = max(inserts, self._inserts), max(steps, self._steps)
