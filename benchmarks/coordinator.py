"""Load one buffer Coordinator with many simulated scene writers and a learner; a JSON line per configuration.

Path: the real `Coordinator` on a real zarr ``memory://`` store, served by
`buffer.service.CoordinatorServer`, driven through `CoordinatorClient`. In Ray mode a scene
worker's `Writer` reaches the coordinator by Ray actor method calls on the hub (a threaded actor,
max_concurrency 64: one thread per call in flight, arguments as plain values), which this
benchmark does not start; the socket service is the same shape (one server thread per
connection, msgpack values over a local socket, the same Coordinator methods), so it loads the
coordinator's lock and data structures as the hub's callers do, plus a comparable RPC cost.
Each simulated writer makes the calls a Ray scene worker's `Writer` makes per record:
``lease(scene)`` then ``commit(slot, version, summary)`` with a real summary (byte count,
disparity and AO histograms), as fast as it can, no arrays written. (Its per-record heartbeat
goes to the hub's worker registry, a separate lock, and is not simulated.)

Writers are threads, one connection each, spread over --processes writer processes started
once for the whole grid (so client-side Python does not share the coordinator's GIL). The
learner is its own process: ``sample(8)`` at 20 batches/s (a GPU learner's pace) and
``stats()`` every 2 s (the hub's metrics export). Writer i writes scene ``i mod scenes``.

One Coordinator per capacity (opening rebuilds its index from the store's meta rows: a
fixed cost that grows with capacity). Before each scene count it is filled in process with
`capacity` lease + commit pairs, round robin over the scenes, so that leases run in the
steady state of a full buffer, evicting, with every scene present. Per configuration:
operations/s (leases + commits + samples + stats calls in the timed window), records/s,
batches/s, p50 / p99 latency in ms of each call as its caller sees it (round trip included),
and the coordinator process's CPU seconds per operation (its process CPU time over the window
/ operations; the writers and the learner run in other processes). --rate paces each writer
(records/s) instead of flat out. The last line sums the grid up.
Usage: python benchmarks/coordinator.py [--seconds S] [--quick] [--rate R] [--plot out.png]
"""
from __future__ import annotations

import argparse
import gc
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

# benchmarks/buffer.py is named like the package: import the packages from the repository root.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE] + [str(_HERE.parent)]

import numpy as np  # noqa: E402

from buffer import BufferConfig, Coordinator, CoordinatorClient, CoordinatorServer, Store  # noqa: E402
from buffer.stats import sample_summary  # noqa: E402

WRITERS = (16, 64, 256)
CAPACITIES = (1_000, 10_000, 100_000)
SCENES = (3, 30, 300)
QUICK = {"writers": (16, 64), "capacities": (1_000,), "scenes": (3, 30)}
BATCH, BATCHES_PER_S, STATS_EVERY = 8, 20.0, 2.0
GOAL_MS = 10.0
META_BYTES = 512


def summary() -> dict:
    """A real commit summary (histograms of a small render-like sample)."""
    h, w = 64, 96
    disparity = np.linspace(0, 100, h * w, dtype=np.float32).reshape(h, w)  # [H,W]
    ao = np.linspace(0, 1, h * w, dtype=np.float32).reshape(h, w).astype(np.float16)
    return sample_summary({"disparity": disparity, "ao": ao}, 4_423_680)


def percentiles(ms: list[float]) -> dict:
    if not ms:
        return {"p50": None, "p99": None, "n": 0}
    return {"p50": round(float(np.percentile(ms, 50)), 3), "p99": round(float(np.percentile(ms, 99)), 3),
            "n": len(ms)}


# -- child processes: writers and the learner ---------------------------------------------------

def _ready(client: CoordinatorClient, out: dict) -> None:
    """Open this thread's connection, say so, and wait for the start time."""
    client.is_current(0, 0)
    out["connected"].release()
    out["go"].wait()


def _writer_thread(client: CoordinatorClient, scene: str, job: dict, out: dict) -> None:
    note = summary()
    _ready(client, out)
    lease_ms, commit_ms, timeouts = [], [], 0
    period = 1 / job["rate"] if job["rate"] else 0.0
    due = job["start"] + period * out["rng"].random()  # paced writers start out of step
    while time.time() < job["end"]:
        if period:
            time.sleep(max(0.0, due - time.time()))
            due = max(due + period, time.time() - period)  # a late record does not bunch up
        t0 = time.perf_counter()
        pair = client.lease(scene, timeout=10.0)
        t1 = time.perf_counter()
        lease_ms.append(1000 * (t1 - t0))
        if pair is None:
            timeouts += 1
            continue
        client.commit(pair[0], pair[1], note)
        commit_ms.append(1000 * (time.perf_counter() - t1))
    client.close()
    with out["lock"]:
        out["lease"] += lease_ms
        out["commit"] += commit_ms
        out["timeouts"] += timeouts


def _learner(client: CoordinatorClient, job: dict, out: dict) -> None:
    _ready(client, out)
    due = job["start"]
    while True:
        time.sleep(max(0.0, due - time.time()))
        if time.time() >= job["end"]:
            break
        t0 = time.perf_counter()
        got = client.sample(BATCH, timeout=10.0)
        out["sample"].append(1000 * (time.perf_counter() - t0))
        out["empty"] += int(len(got) != BATCH)
        due = max(due + 1 / BATCHES_PER_S, time.time() - 1 / BATCHES_PER_S)  # a late batch does not bunch up
    client.close()


def _stats(client: CoordinatorClient, job: dict, out: dict) -> None:
    _ready(client, out)
    due = job["start"] + STATS_EVERY / 2
    while due < job["end"]:
        time.sleep(max(0.0, due - time.time()))
        t0 = time.perf_counter()
        client.stats()
        out["stats"].append(1000 * (time.perf_counter() - t0))
        due += STATS_EVERY
    client.close()


def child() -> None:
    """Runs jobs read as JSON lines on stdin ({"scenes": [...]} writers or {"learner": true}):
    opens the connections, prints "ready", reads {"start", "end"} (unix seconds), runs, and
    answers with one JSON line of latencies in ms."""
    print("ready", flush=True)
    for line in sys.stdin:
        job = json.loads(line)
        client = CoordinatorClient(job["address"], bytes.fromhex(job["key"]))
        out = {"lock": threading.Lock(), "lease": [], "commit": [], "timeouts": 0, "sample": [], "stats": [],
               "empty": 0, "connected": threading.Semaphore(0), "go": threading.Event(),
               "rng": np.random.default_rng(job.get("seed", 0))}
        if job.get("learner"):
            threads = [threading.Thread(target=_learner, args=(client, job, out)),
                       threading.Thread(target=_stats, args=(client, job, out))]
        else:
            threads = [threading.Thread(target=_writer_thread, args=(client, scene, job, out))
                       for scene in job["scenes"]]
        for t in threads:
            t.start()
        for _ in threads:
            out["connected"].acquire()
        print("ready", flush=True)
        job.update(json.loads(sys.stdin.readline()))
        out["go"].set()
        for t in threads:
            t.join()
        print(json.dumps({k: out[k] for k in ("lease", "commit", "timeouts", "sample", "stats", "empty")}), flush=True)


# -- the driver ---------------------------------------------------------------------------------

def open_coordinator(capacity: int) -> Coordinator:
    """A Coordinator over a new memory:// store of 4x4 samples (no arrays are written)."""
    url = f"memory://nsf-bench-coordinator-{os.getpid()}-{capacity}"
    store = Store.create(url, capacity, 4, 4, meta_bytes=META_BYTES)
    config = BufferConfig(url=url, capacity=capacity, height=4, width=4, meta_bytes=META_BYTES, min_fill=BATCH,
                          seed=0, snapshot_seconds=10.0)
    return Coordinator(config, store=store)


def fill(coordinator: Coordinator, scenes: int) -> None:
    """Commit one record per slot, round robin over `scenes` scenes (in process)."""
    note = summary()
    for i in range(coordinator.config.capacity):
        slot, version = coordinator.lease(f"scene{i % scenes}", timeout=10.0)
        coordinator.commit(slot, version, note)


def _send(p: subprocess.Popen, message: dict) -> None:
    p.stdin.write(json.dumps(message) + "\n")
    p.stdin.flush()


def run_config(coordinator: Coordinator, server: CoordinatorServer, procs: list[subprocess.Popen],
               writers: int, scenes: int, seconds: float, rate: float) -> dict:
    job = {"address": server.address, "key": server.authkey.hex(), "rate": rate}
    *writer_procs, learner = procs
    names = [f"scene{i % scenes}" for i in range(writers)]
    for k, p in enumerate(writer_procs):
        _send(p, dict(job, scenes=names[k::len(writer_procs)], seed=k))
    _send(learner, dict(job, learner=True))
    for p in procs:
        if p.stdout.readline().strip() != "ready":
            raise SystemExit("coordinator.py: a writer process failed (see its error above)")
    start = time.time() + 0.2
    job.update(start=start, end=start + seconds)
    for p in procs:
        _send(p, {"start": job["start"], "end": job["end"]})
    time.sleep(max(0.0, start - time.time()))
    cpu0 = time.process_time()
    time.sleep(max(0.0, job["end"] - time.time()))
    cpu = time.process_time() - cpu0
    load = os.getloadavg()[0]
    replies = [json.loads(p.stdout.readline()) for p in procs]
    lease = [x for r in replies for x in r["lease"]]
    commit = [x for r in replies for x in r["commit"]]
    sample, stats = replies[-1]["sample"], replies[-1]["stats"]
    ops = len(lease) + len(commit) + len(sample) + len(stats)
    result = {"benchmark": "coordinator", "writers": writers, "writer_rate": rate,
              "capacity": coordinator.config.capacity, "scenes": scenes, "seconds": seconds, "ops_per_s": round(ops / seconds, 1),
              "records_per_s": round(len(commit) / seconds, 1), "batches_per_s": round(len(sample) / seconds, 2),
              "lease_ms": percentiles(lease), "commit_ms": percentiles(commit), "sample_ms": percentiles(sample),
              "stats_ms": percentiles(stats), "cpu_s_per_op": cpu / ops if ops else None,
              "coordinator_cpu_s": round(cpu, 3), "lease_timeouts": sum(r["timeouts"] for r in replies),
              "short_batches": replies[-1]["empty"], "load_1min": round(load, 2)}
    worst = [result[k]["p99"] for k in ("lease_ms", "commit_ms", "sample_ms")]
    result["worst_p99_ms"] = None if None in worst else max(worst)
    result["goal_met"] = result["worst_p99_ms"] is not None and result["worst_p99_ms"] < GOAL_MS
    return result


def plot(results: list[dict], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    ops = (("lease_ms", "lease"), ("commit_ms", "commit"), ("sample_ms", "sample (batch of 8)"))
    fig, axes = plt.subplots(1, 3, figsize=(12, 4), sharey=True)
    keys = sorted({(r["capacity"], r["scenes"]) for r in results})
    for ax, (key, title) in zip(axes, ops):
        for capacity, scenes in keys:
            rows = sorted((r for r in results if (r["capacity"], r["scenes"]) == (capacity, scenes)),
                          key=lambda r: r["writers"])
            ax.plot([r["writers"] for r in rows], [r[key]["p99"] for r in rows], marker="o",
                    label=f"{capacity:,} slots, {scenes} scenes")
        ax.axhline(GOAL_MS, color="k", linestyle="--", linewidth=0.8, label=f"goal {GOAL_MS:g} ms")
        ax.set_xscale("log", base=2)
        writers = sorted({r["writers"] for r in results})
        ax.set_xticks(writers, [str(w) for w in writers])
        ax.set_yscale("log")
        ax.set_xlabel("simulated writers")
        ax.set_title(f"{title}: p99 latency")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("p99 latency per call (ms, log scale)")
    axes[-1].legend(fontsize=7, loc="upper left")
    rate = results[0]["writer_rate"]
    pace = f"each writer {rate:g} records/s" if rate else "each writer leasing + committing flat out"
    fig.suptitle(f"One coordinator over the socket service: {pace}, learner sampling 20 batches/s", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=64)


def _counts(text: str) -> tuple[int, ...]:
    """A comma-separated list of positive integers (an argparse type)."""
    try:
        values = tuple(int(v) for v in text.split(","))
    except ValueError:
        values = ()
    if not values or min(values) <= 0:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of positive integers, e.g. 16,64")
    return values


def main() -> None:
    if sys.argv[1:2] == ["--child"]:
        child()
        return
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="timed seconds per configuration (default 5)")
    parser.add_argument("--quick", action="store_true",
                        help=f"a tiny grid: writers {QUICK['writers']}, capacity {QUICK['capacities']}, "
                             f"scenes {QUICK['scenes']}, 1 s each")
    parser.add_argument("--rate", type=float, default=0.0,
                        help="records/s per writer (default 0: flat out, each writer leases again as soon as "
                             "it has committed)")
    for name, default in (("writers", WRITERS), ("capacities", CAPACITIES), ("scenes", SCENES)):
        parser.add_argument(f"--{name}", type=_counts, default=None,
                            help=f"comma-separated {name} to run instead (default {','.join(map(str, default))})")
    parser.add_argument("--processes", type=int, default=4, help="writer processes the writer threads share")
    parser.add_argument("--plot", type=Path, default=None, help="write p99 latency vs writers to this PNG")
    args = parser.parse_args()
    grid = dict(QUICK if args.quick else {"writers": WRITERS, "capacities": CAPACITIES, "scenes": SCENES})
    grid.update({name: getattr(args, name) for name in grid if getattr(args, name)})
    seconds = 1.0 if args.quick and args.seconds == parser.get_default("seconds") else args.seconds
    if seconds <= 0 or args.processes <= 0 or args.rate < 0:
        raise SystemExit("coordinator.py: --seconds and --processes must be positive, --rate at least 0")
    cmd = [sys.executable, __file__, "--child"]
    procs = [subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
             for _ in range(args.processes + 1)]
    for p in procs:
        if p.stdout.readline().strip() != "ready":
            raise SystemExit("coordinator.py: a writer process failed to start (see its error above)")
    results = []
    try:
        for capacity in grid["capacities"]:
            t0 = time.perf_counter()
            coordinator = open_coordinator(capacity)
            server = CoordinatorServer(coordinator)
            print(f"coordinator: {capacity} slots opened in {time.perf_counter() - t0:.1f} s", file=sys.stderr,
                  flush=True)
            for scenes in grid["scenes"]:
                t0 = time.perf_counter()
                fill(coordinator, scenes)
                gc.collect()  # the fill's full collection, before the clock rather than in the first run
                print(f"coordinator: {capacity} slots filled with {scenes} scenes in {time.perf_counter() - t0:.1f} s",
                      file=sys.stderr, flush=True)
                for writers in grid["writers"]:
                    result = run_config(coordinator, server, procs, writers, scenes, seconds, args.rate)
                    results.append(result)
                    print(json.dumps(result), flush=True)
            server.close()
            coordinator.close()
    finally:
        for p in procs:
            p.stdin.close()
            p.wait()
    if args.plot:
        plot(results, args.plot)
    met = [r for r in results if r["goal_met"]]
    print(json.dumps({"benchmark": "coordinator", "summary": True, "configs": len(results), "goal_ms": GOAL_MS,
                      "goal_met": len(met), "max_writers_meeting_goal": max((r["writers"] for r in met), default=0),
                      "worst_p99_ms": max((r["worst_p99_ms"] for r in results if r["worst_p99_ms"] is not None), default=None),
                      "cores": os.cpu_count(), "load_1min": round(os.getloadavg()[0], 2)}))


if __name__ == "__main__":
    main()
