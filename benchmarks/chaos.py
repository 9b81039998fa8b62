"""Chaos soak: the streaming job on a local Ray cluster while its processes are SIGKILLed; prints one JSON line.

Starts a Ray head here (token authentication on, its own temporary folder), runs `nsf run
configs/job-tiny.yaml --address ...` as a driver process in a fresh namespace with small overrides
(three procedural scenes rendered exactly, one worker each, 64x48 samples, a 12-slot buffer,
checkpoints every 10 steps), waits until the learner trains, then for --minutes SIGKILLs one of
the job's processes every --min-interval..--max-interval s: a worker actor, the learner actor or the
hub; with --kill-driver also the driver, followed by `nsf run ... --resume`.
PIDs come from Ray's state API (ray.util.state.list_actors). Every 0.5 s it reads the hub's index
table and job stats: the learner's steps must never fall below its newest checkpoint's step, and a
kill's recovery time runs to the next commit of the killed worker's scene (worker), the next
commit of any scene (hub) or the next learner step (learner, driver). Before each hub kill the
ready samples are noted; one the restarted hub no longer lists without a newer sample in its
slot is lost. At the end the workers are detached, the hub's index table taken, the driver
stopped with SIGTERM (as Ctrl-C would) and the store audited against that table with
buffer.check.audit. JSON: kills and restarts by kind, recovery seconds (p50, max) by kind, torn
samples (reads the learner's Reader found damaged: a current sample's checksums not matching),
reads failing validation, committed samples lost, the driver's exit status. --each-kind-once: the first kills are one of each kind, in
random order. Usage: python benchmarks/chaos.py [--minutes M] [--each-kind-once] [--kill-driver]
"""
from __future__ import annotations

import argparse
import json
import os
import random
import re
import secrets
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

# benchmarks/ holds files named like the packages (buffer.py): import those from the repository root.
_HERE = Path(__file__).resolve().parent
ROOT = _HERE.parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE] + [str(ROOT)]

RAY = Path(sys.executable).with_name("ray")
KINDS = ("worker", "learner", "hub")
CLASSES = {"worker": "WorkerActor", "learner": "LearnerActor", "hub": "HubActor"}
SCENES = ["synth:tiny-room:room", "synth:tiny-forward:forward", "synth:tiny-objects:objects"]
SMALL = [f"scenes={json.dumps(SCENES)}", "synth.width=64", "synth.height=48", "synth.views=6", "buffer.capacity=12",
         "buffer.height=48", "buffer.width=64", "buffer.min_fill=4", "buffer.samples_per_insert=0",
         "workers.renderer=exact", "workers.num_cpus=0.25", "workers.max_restarts=-1", "learner.crop=[48,64]",
         "learner.steps=1000000", "learner.checkpoint_every=10", "learner.image_every=0",
         "runtime.learner_num_cpus=0.5", "runtime.learner_max_restarts=-1", "runtime.status_every=10"]
POLL_SECONDS = 0.5
CALL_SECONDS = 10.0      # a hub call taking longer (the hub restarting) is skipped


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def checkpoint_step(path: str | None) -> int:
    match = re.search(r"step_(\d+)\.pt$", path or "")
    return int(match.group(1)) if match else 0


def percentile(values: list[float], q: float) -> float | None:
    if not values:
        return None
    ordered = sorted(values)
    return round(ordered[min(len(ordered) - 1, int(round(q * (len(ordered) - 1))))], 2)


class Cluster:
    """A Ray head on this machine (token auth, dashboard on 127.0.0.1 for the state API)."""

    def __init__(self, temp: Path, cpus: int) -> None:
        os.environ["RAY_AUTH_TOKEN"] = secrets.token_hex(32)   # the driver and the actors inherit it
        self.port = free_port()
        self.address = f"127.0.0.1:{self.port}"
        self.head = subprocess.Popen([str(RAY), "start", "--head", f"--port={self.port}", f"--num-cpus={cpus}",
                                      "--include-dashboard=true", "--dashboard-host=127.0.0.1",
                                      f"--dashboard-port={free_port()}", "--disable-usage-stats", "--block",
                                      # not the agent's fixed default port: another cluster here may hold it
                                      f"--dashboard-agent-listen-port={free_port()}",
                                      f"--temp-dir={temp}"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + 300
        while subprocess.run([str(RAY), "status", f"--address={self.address}"], capture_output=True).returncode:
            if time.monotonic() > deadline or self.head.poll() is not None:
                raise RuntimeError("the Ray head did not start")
            time.sleep(1.0)

    def stop(self) -> None:
        self.head.terminate()
        try:
            self.head.wait(timeout=60)
        except subprocess.TimeoutExpired:
            self.head.kill()
            self.head.wait()


class Watcher:
    """Reads the hub every POLL_SECONDS on a thread: when each ready (slot, version) was first seen,
    the learner figures, and steps that fell below the newest checkpoint seen before."""

    def __init__(self, namespace: str) -> None:
        self.namespace = namespace
        self.lock = threading.Lock()
        self.seen: dict[tuple[int, int], tuple[str, float]] = {}   # ready pair -> (scene, first seen, monotonic)
        self.learner: list[tuple[int, dict]] = []                  # (driver, the hub's learner figures)
        self.newest_checkpoint = 0
        self.went_back: list[str] = []
        self.torn: dict[tuple, int] = {}                           # (driver, learner restart) -> torn samples
        self.failed_validation = 0
        self.driver = 0                                            # which driver's hub answers (resume: +1)
        self.last_table: list[list] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def hub(self):
        import ray
        from nsf.job.cluster.actors import HUB_NAME
        return ray.get_actor(HUB_NAME, namespace=self.namespace)

    def table(self) -> list[list] | None:
        import ray
        try:
            return ray.get(self.hub().index_table.remote(), timeout=CALL_SECONDS)
        except Exception:  # noqa: BLE001 - the hub restarting, or between two drivers
            return None

    def _loop(self) -> None:
        import ray
        while not self._stop.wait(POLL_SECONDS):
            try:
                hub = self.hub()
                table = ray.get(hub.index_table.remote(), timeout=CALL_SECONDS)
                stats = ray.get(hub.job_stats.remote(), timeout=CALL_SECONDS)
            except Exception:  # noqa: BLE001 - the hub restarting, or between two drivers
                continue
            now = time.monotonic()
            with self.lock:
                self.last_table = table
                for slot, state, version, scene in table:
                    if state == "ready":
                        self.seen.setdefault((slot, version), (scene, now))
                lr = stats["learner"]
                self.failed_validation = max(self.failed_validation, int(stats.get("failed_validation", 0)))
                if "updated" not in lr:      # nothing reported to this hub yet
                    continue
                self.learner.append((self.driver, lr))
                if lr["steps"] < self.newest_checkpoint:
                    self.went_back.append(f"step {lr['steps']} after checkpoint {self.newest_checkpoint}")
                self.newest_checkpoint = max(self.newest_checkpoint, checkpoint_step(lr.get("checkpoint")))
                key = (self.driver, lr.get("restarts", 0))
                self.torn[key] = max(self.torn.get(key, 0), int(lr.get("torn_samples", 0)))

    def first_commit_after(self, t: float, scene: str | None, before: set) -> float | None:
        with self.lock:
            times = [seen for pair, (s, seen) in self.seen.items()
                     if seen > t and pair not in before and (scene is None or s == scene)]
        return min(times) - t if times else None

    def first_report_after(self, wall: float, driver: int, restarts: int | None) -> float | None:
        """Seconds from unix time `wall` to the first learner report after it of a later driver
        than `driver`, or (restarts not None) of a learner that it restarted >= `restarts` times."""
        with self.lock:
            times = [lr["updated"] for d, lr in self.learner if lr["updated"] > wall and (
                d > driver or (restarts is not None and lr.get("restarts", 0) >= restarts))]
        return min(times) - wall if times else None

    def latest_learner(self) -> dict:
        with self.lock:
            return dict(self.learner[-1][1]) if self.learner else {}

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=30)


def actors(address: str, namespace: str, kind: str, alive: bool = True) -> list:
    """Ray's state API entries of the job's actors of `kind` (the ALIVE ones, or all)."""
    from ray.util.state import list_actors
    filters = [("class_name", "=", CLASSES[kind])] + ([("state", "=", "ALIVE")] if alive else [])
    return [a for a in list_actors(address=address, filters=filters, limit=1000, detail=True,
                                   raise_on_missing_output=False) if a.ray_namespace == namespace]


class Soak:
    def __init__(self, args, workspace: Path, cluster: Cluster) -> None:
        self.args, self.workspace, self.cluster = args, workspace, cluster
        self.namespace = f"chaos-{secrets.token_hex(4)}"
        self.log = (args.log or workspace / "driver.log").open("a")
        self.drivers: list[subprocess.Popen] = []
        self.kills: list[dict] = []
        self.lost_at_hub_restart = 0

    def start_driver(self, resume: bool) -> subprocess.Popen:
        sets = [arg for item in SMALL + list(self.args.overrides) + [f"runtime.namespace={self.namespace}"]
                for arg in ("--set", item)]
        command = [sys.executable, "-m", "nsf", "run", str(self.args.config), "--address", self.cluster.address,
                   "--workspace", str(self.workspace), *sets] + (["--resume"] if resume else [])
        driver = subprocess.Popen(command, stdout=self.log, stderr=subprocess.STDOUT, cwd=ROOT,
                                  env=dict(os.environ, OMP_NUM_THREADS="1"))
        self.drivers.append(driver)
        return driver

    def wait_training(self, watcher: Watcher, timeout: float = 1800.0) -> None:
        """Until the learner reports steps and every scene has a sample (or the driver failed)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.drivers[-1].poll() is not None:
                raise RuntimeError(f"the driver exited with {self.drivers[-1].returncode} (see {self.log.name})")
            scenes = {scene for scene, _ in watcher.seen.values()}
            if watcher.latest_learner().get("steps", 0) >= 1 and len(scenes) == len(SCENES):
                return
            time.sleep(1.0)
        raise RuntimeError("the job did not start training")

    def kill(self, kind: str, watcher: Watcher) -> bool:
        """SIGKILL one process of `kind` -> whether there was one to kill."""
        entry = {"kind": kind, "scene": None, "driver": watcher.driver}
        if kind == "driver":
            pid = self.drivers[-1].pid
        else:
            alive = [a for a in actors(self.cluster.address, self.namespace, kind) if a.pid]
            if not alive:
                return False
            victim = random.choice(alive)
            pid = victim.pid
            if kind == "worker":
                entry["scene"] = victim.name.split(":", 1)[1].rsplit("#", 1)[0]
            if kind == "learner":
                entry["restarts"] = watcher.latest_learner().get("restarts", 0) + 1
        table = watcher.table() or watcher.last_table      # just before the kill
        before = entry["before"] = {(slot, version) for slot, state, version, _ in table if state == "ready"}
        entry["t"] = time.monotonic()
        entry["wall"] = time.time()
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            return False
        self.kills.append(entry)
        if kind == "driver":
            self.drivers[-1].wait()
            watcher.driver += 1
            self.start_driver(resume=True)
        if kind == "hub":
            self.lost_at_hub_restart += self.check_hub_restart(before, watcher)
        return True

    @staticmethod
    def check_hub_restart(before: set, watcher: Watcher, timeout: float = 300.0) -> int:
        """Ready samples the restarted hub no longer lists while their slot holds no newer sample
        (a few seconds after it answers: a lease of the old hub that evicted one may still commit)."""
        deadline = time.monotonic() + timeout
        time.sleep(1.0)
        table = None
        while table is None and time.monotonic() < deadline:
            table = watcher.table()
        if table is None:
            return len(before)
        time.sleep(3.0)
        table = watcher.table() or table
        now = {slot: (state, version) for slot, state, version, _ in table}
        return sum(now[slot][0] == "free" or (now[slot][0] == "ready" and now[slot][1] < version)
                   for slot, version in before if (now[slot][0], now[slot][1]) != ("ready", version))

    def recovery(self, watcher: Watcher) -> dict[str, list[float | None]]:
        out: dict[str, list[float | None]] = {}
        for k in self.kills:
            if k["kind"] == "worker":
                seconds = watcher.first_commit_after(k["t"], k["scene"], k["before"])
            elif k["kind"] == "hub":
                seconds = watcher.first_commit_after(k["t"], None, k["before"])
            else:
                seconds = watcher.first_report_after(k["wall"], k["driver"], k.get("restarts"))
            out.setdefault(k["kind"], []).append(seconds)
        return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0, help="how long the kills go on")
    parser.add_argument("--min-interval", type=float, default=10.0, help="shortest pause between kills, seconds")
    parser.add_argument("--max-interval", type=float, default=30.0, help="longest pause between kills, seconds")
    parser.add_argument("--each-kind-once", action="store_true", help="the first kills: one of each kind")
    parser.add_argument("--kill-driver", action="store_true", help="also SIGKILL the driver, then `nsf run --resume`")
    parser.add_argument("--cpus", type=int, default=4, help="CPUs of the Ray head started here")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--config", default=str(ROOT / "configs" / "job-tiny.yaml"))
    parser.add_argument("--workspace", type=Path, help="default: a temporary folder")
    parser.add_argument("--log", type=Path, help="the drivers' output (default: WORKSPACE/driver.log)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    args = parser.parse_args()
    if not 0 < args.min_interval <= args.max_interval:
        parser.error(f"--min-interval {args.min_interval:g} / --max-interval {args.max_interval:g}: "
                     f"need 0 < min <= max")
    random.seed(args.seed)
    workspace = (args.workspace or Path(tempfile.mkdtemp(prefix="nsf-chaos-"))).resolve()
    workspace.mkdir(parents=True, exist_ok=True)
    print(json.dumps(soak(args, workspace)), flush=True)


def soak(args, workspace: Path) -> dict:
    import ray

    from buffer.check import audit
    cluster = Cluster(Path(tempfile.mkdtemp(prefix="ray-", dir="/tmp")), args.cpus)
    began = time.time()
    job = Soak(args, workspace, cluster)
    watcher = None
    try:
        ray.init(address=cluster.address, namespace=job.namespace, log_to_driver=False, logging_level="ERROR")
        job.start_driver(resume=False)
        watcher = Watcher(job.namespace)
        job.wait_training(watcher)
        kinds = list(KINDS) + (["driver"] if args.kill_driver else [])
        first = random.sample(kinds, len(kinds)) if args.each_kind_once else []
        end = time.monotonic() + args.minutes * 60
        while time.monotonic() < end or first:
            time.sleep(random.uniform(args.min_interval, args.max_interval))
            if job.drivers[-1].poll() is not None:
                break
            kind = first.pop(0) if first else random.choice(kinds)
            if not job.kill(kind, watcher) and args.each_kind_once and kind not in first:
                first.append(kind)       # none to kill now (restarting): later
        # let the last kills recover, then stop producing and note what the hub holds as committed
        settle = time.monotonic() + 300
        while time.monotonic() < settle and any(None in v for v in job.recovery(watcher).values()):
            time.sleep(1.0)
        kills_by_kind = {kind: sum(k["kind"] == kind for k in job.kills) for kind in kinds}
        restarts = {kind: sum(a.num_restarts for a in actors(cluster.address, job.namespace, kind, alive=False))
                    for kind in ("worker", "hub")}
        restarts["learner"] = len(actors(cluster.address, job.namespace, "learner", alive=False)) - len(job.drivers)
        driver_alive = job.drivers[-1].poll() is None
        from nsf.job.cluster.attach import detach_scene
        for scene in SCENES:
            detach_scene(scene.split(":")[1], cluster.address, job.namespace)
        table = watcher.table()
        job.drivers[-1].send_signal(signal.SIGTERM)
        code = job.drivers[-1].wait(timeout=600)
        watcher.close()
        learner = watcher.latest_learner()     # the driver's last report (its final checkpoint) when seen
        recovery = job.recovery(watcher)
        url = str(workspace / "buffers" / "tiny")
        audited = audit(table, url) if table is not None else {"lost_committed": None}
        lost = None if audited["lost_committed"] is None else audited["lost_committed"] + job.lost_at_hub_restart
        return {"minutes": args.minutes, "kills": kills_by_kind, "restarts": restarts,
                "recovery_s": {kind: {"p50": percentile([s for s in v if s is not None], 0.5),
                                      "max": percentile([s for s in v if s is not None], 1.0),
                                      "unrecovered": sum(s is None for s in v)} for kind, v in recovery.items()},
                "samples_lost": lost, "lost_at_hub_restart": job.lost_at_hub_restart, **audited,
                "torn": sum(watcher.torn.values()), "failed_validation": watcher.failed_validation,
                "step_went_back": watcher.went_back, "learner_steps": learner.get("steps"),
                "newest_checkpoint_step": watcher.newest_checkpoint, "driver_alive_at_end": driver_alive,
                "exit_code": code, "seconds": round(time.time() - began, 1), "workspace": str(workspace)}
    finally:
        if watcher is not None:
            watcher.close()
        for driver in job.drivers:
            if driver.poll() is None:
                driver.kill()
                driver.wait()
        ray.shutdown()
        cluster.stop()
        job.log.close()


if __name__ == "__main__":
    main()
