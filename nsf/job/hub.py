"""`JobHub`: the job's buffer Coordinator (`coordinator`) plus the job's registry of workers and
learner figures.

One object per running job (a named detached Ray actor in Ray mode, a plain object in local
mode). It holds the buffer Coordinator as `coordinator`: writers and readers of local mode use that
object; in Ray mode the hub actor answers the coordinator's methods by forwarding them to it
(nsf.job.cluster.actors.HubActor). It also answers who is producing: workers register (a second
registration of the same worker id is a restart), send heartbeats with their counters (the
reply says whether to keep running) and report failures; the job driver reports the learner's
figures. `job_stats()` = the buffer's `stats()` plus ``"workers"`` and ``"learner"``.
A worker's state: pending (asked for, not placed or started yet), starting, running, exited,
failed, withdrawn (stopped while pending).
Every argument and return value is a plain msgpack-able value. Times are seconds.
"""
from __future__ import annotations

import threading
import time
import uuid

from buffer import BufferConfig, Coordinator

ALIVE_SECONDS = 30.0     # a running worker silent for longer (and 5x its triplet time) is not alive


# what a registry entry keeps across a hub restart (plain values; SceneWorker counters start
# again with the worker's next heartbeat, except the rejections the buffer has counted already)
_KEPT = ("scene", "state", "restarts", "registered", "last_seen", "error", "rejected", "stop", "demand",
         "pid", "node", "ip", "index")


class JobHub:
    """The registry and the learner's figures survive a restart of the hub: they are kept in the
    buffer's snapshot (`Coordinator.keeper` / `kept`, msgpack), so a restarted hub (Ray restarts
    its actor) still counts each worker's restarts of this run, shows the learner's last figures
    and the job's uptime. A kept worker entry is marked "rejoin": its next heartbeat gets None, so the
    worker registers again; a registration from the same process (pid and node) is that worker
    rejoining, from another process a restart."""

    def __init__(self, config: BufferConfig, job: dict, run_id: str | None = None) -> None:
        """run_id: names one run of the job (`nsf run`), the same for every restart of its hub;
        None: a new one. Only a hub of the same run takes on what the snapshot kept."""
        self.coordinator = Coordinator(config)   # rebuilds its index from the store (a restarted hub too)
        self.job = job
        self.run_id = run_id or uuid.uuid4().hex
        self.lock = threading.Lock()
        kept = self.coordinator.kept if self.coordinator.kept.get("run") == self.run_id else {}
        self.workers: dict[str, dict] = {i: dict(w, rejoin=True) for i, w in (kept.get("workers") or {}).items()}
        # the learner's last figures as of the snapshot, marked "restored" and without "updated"
        # (the time of a live report) until the learner reports to this hub: they may be older
        # than what it reported just before the restart (a checkpoint taken since, say)
        learner = kept.get("learner")
        self.learner: dict = ({**{k: v for k, v in learner.items() if k != "updated"}, "state": "restored"}
                              if learner else {"state": "starting", "steps": 0})
        self.started = float(kept.get("started", time.time()))
        self.coordinator.keeper = self._kept

    def _kept(self) -> dict:
        """What the buffer's snapshot keeps of this hub (plain values)."""
        with self.lock:
            workers = {i: {k: w[k] for k in _KEPT if k in w} for i, w in self.workers.items()}
            return {"run": self.run_id, "workers": workers, "learner": dict(self.learner),
                    "started": self.started}

    def job_config(self) -> dict:
        """The job's config as plain values (nsf.config.to_dict of its JobConfig)."""
        return self.job

    # -- workers ---------------------------------------------------------------------------
    def expect_worker(self, worker_id: str, scene: str, demand: dict) -> None:
        """A worker was asked for and waits for its resources (demand: Ray resource name ->
        amount) and process; state "pending" until it registers."""
        with self.lock:
            self.workers[worker_id] = {"scene": scene, "state": "pending", "restarts": 0, "registered": None,
                                       "last_seen": time.time(), "error": None, "rendered": 0, "rejected": {},
                                       "seconds_per_triplet": None, "stop": False, "demand": dict(demand)}

    def register_worker(self, worker_id: str, scene: str, info: dict) -> int:
        """A worker (re)started, or rejoined a restarted hub; info: pid, node, ... -> how often it
        was restarted before."""
        with self.lock:
            old = self.workers.get(worker_id)
            rejoin = bool(old and old.get("rejoin")) and all(old.get(k) == info.get(k) for k in ("pid", "node"))
            restarts = 0 if old is None or old["registered"] is None else old["restarts"] + int(not rejoin)
            self.workers[worker_id] = {"scene": scene, "state": "starting", "restarts": restarts,
                                       "registered": time.time(), "last_seen": time.time(), "error": None,
                                       "rendered": 0, "rejected": dict(old.get("rejected") or {}) if rejoin else {},
                                       "seconds_per_triplet": None,
                                       "stop": bool(old and old["stop"]), "demand": (old or {}).get("demand", {}),
                                       **dict(info)}
            return restarts

    def heartbeat(self, worker_id: str, stats: dict) -> bool | None:
        """A worker's counters (SceneWorker.stats()); -> False when it should stop, None when this
        hub does not know it yet (a restarted hub: kept entries wait for it): register again.
        Renders its quality gate rejected since the last heartbeat are counted by the buffer
        (per scene and reason in its stats(), beside the records the writers refused)."""
        with self.lock:
            w = self.workers.get(worker_id)
            if w is None or w.get("rejoin"):
                return None
            before = w.get("rejected") or {}
            new = {reason: int(n) - int(before.get(reason, 0)) for reason, n in (stats.get("rejected") or {}).items()}
            w.update(stats, last_seen=time.time())
            if w["state"] == "starting":
                w["state"] = "running"
            keep, scene = not w["stop"], w["scene"]
        for reason, count in sorted(new.items()):
            if count > 0:
                self.coordinator.report_rejected(scene, count, reason)
        return keep

    def worker_failed(self, worker_id: str, message: str) -> None:
        with self.lock:
            if worker_id in self.workers:
                self.workers[worker_id].update(state="failed", error=str(message), last_seen=time.time())

    def worker_exited(self, worker_id: str) -> None:
        with self.lock:
            if worker_id in self.workers and self.workers[worker_id]["state"] != "failed":
                self.workers[worker_id].update(state="exited", last_seen=time.time())

    def stop_workers(self, scene: str | None = None) -> list[str]:
        """Ask the workers of `scene` (None: all) to stop after their current triplet -> their ids
        (a pending one is "withdrawn": it stops as soon as it registers)."""
        with self.lock:
            ids = [i for i, w in self.workers.items() if scene is None or w["scene"] == scene]
            for i in ids:
                self.workers[i]["stop"] = True
                if self.workers[i]["state"] == "pending":
                    self.workers[i]["state"] = "withdrawn"
            return ids

    def worker_table(self) -> dict:
        """{worker id: its registry entry, with "alive"}."""
        now = time.time()
        with self.lock:
            out = {}
            for i, w in self.workers.items():
                spt = w.get("seconds_per_triplet") or 0.0
                alive = w["state"] in ("starting", "running") and now - w["last_seen"] < max(ALIVE_SECONDS, 5 * spt)
                out[i] = dict(w, alive=alive)
            return out

    # -- learner ---------------------------------------------------------------------------
    def report_learner(self, figures: dict) -> None:
        with self.lock:
            self.learner = dict(figures, updated=time.time())

    # -- everything ------------------------------------------------------------------------
    def job_stats(self) -> dict:
        """`stats()` of the buffer plus "workers" {alive, pending, restarts, failed, per_worker, per_scene}
        and "learner" (the driver's last report) and "job" (name, scenes, uptime)."""
        out = self.coordinator.stats()
        table = self.worker_table()
        per_scene: dict[str, dict] = {}
        for w in table.values():
            s = per_scene.setdefault(w["scene"], {"workers": 0, "alive": 0, "pending": 0, "restarts": 0, "rendered": 0})
            s["workers"] += 1
            s["alive"] += int(w["alive"])
            s["pending"] += int(w["state"] == "pending")
            s["restarts"] += w["restarts"]
            s["rendered"] += int(w.get("rendered") or 0)
        out["workers"] = {"alive": sum(w["alive"] for w in table.values()),
                          "pending": sum(w["state"] == "pending" for w in table.values()),
                          "restarts": sum(w["restarts"] for w in table.values()),
                          "failed": sum(w["state"] == "failed" for w in table.values()),
                          "per_worker": table, "per_scene": per_scene}
        with self.lock:
            out["learner"] = dict(self.learner)
        out["job"] = {"name": self.job.get("name"), "scenes": sorted(per_scene), "uptime": time.time() - self.started}
        return out

    def close(self) -> None:
        """Close the buffer coordinator: its last snapshot; blocked leases and samples raise BufferError."""
        self.coordinator.close()
