"""Replay-buffer throughput against plain .npy files, measured in one run; prints one JSON line.

Triplet samples of 768x384 (left/center/right uint8, disparity float32, ao float16: 4.42 MB)
with smooth, render-like content. Writes through Writer (checksums, summary, lease, arrays,
meta, commit) by 1 writer (in process) and by 2 writer processes (as scene workers are; the
coordinator is served over buffer.service: lease and commit, two round trips per record) vs
np.save of the same arrays (one file each) in the same arrangement; reads as validated
batches of 8 through Reader vs np.load of the same files into the same tensors. Buffer and
.npy alternate record by record (batch by batch for reads) so both see the same load on
shared CPUs; write figures use the median seconds per record over --repeats runs, read
throughput the 25th percentile per batch, latencies medians. Neither side fsyncs (on a local
folder the buffer writes sample chunks in place and each meta row to a temporary file then
renames it; np.save writes in place): both leave flushing to the OS, as the buffer does in use.
ratio = npy time / buffer time (> 1: the buffer is faster).
Usage: python benchmarks/buffer.py [--samples N] [--repeats R] [--dir D]
"""
from __future__ import annotations

import argparse
import json
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# This file is named like the package it measures: import the package from the repository root.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE] + [str(_HERE.parent)]

import numpy as np  # noqa: E402
import torch  # noqa: E402

from buffer import (BufferConfig, Coordinator, CoordinatorClient, CoordinatorServer, Reader, Store,  # noqa: E402
                    Writer)
from common.record import NAMES  # noqa: E402

H, W, BATCH = 384, 768, 8


def make_records(n: int, rng: np.random.Generator) -> list[dict]:
    """Smooth images with a little noise (compressible like renders), disparity and AO fields."""
    y, x = np.mgrid[0:H, 0:W].astype(np.float32)
    records = []
    for i in range(n):
        phase = rng.random(3) * 6.28
        image = np.stack([127 + 100 * np.sin(x / (40 + 10 * c) + y / 60 + phase[c]) for c in range(3)], -1)
        image += rng.normal(0, 3, (H, W, 3))
        views = {name: np.clip(np.roll(image, s, axis=1), 0, 255).astype(np.uint8)
                 for name, s in (("left", 4), ("center", 0), ("right", -4))}
        disparity = (20 + 10 * np.sin(x / 90 + phase[0]) + y / 40).astype(np.float32)
        ao = np.clip(0.8 + 0.2 * np.cos(y / 50 + phase[1]), 0, 1).astype(np.float16)
        records.append({**views, "disparity": disparity, "ao": ao,
                        "meta": {"scene": f"s{i % 2}", "baseline": 0.1, "K": np.eye(3).tolist(),
                                 "pose": np.eye(3, 4).tolist(), "nerf_version": "bench", "render_seconds": 0.0}})
    return records


def write_all(npy_root: Path, records: list[dict], first: int, writer: Writer) -> list[list[float]]:
    """Seconds per record through `writer` and as .npy files under `npy_root`, alternating
    record by record so that both see the same load: [[buffer seconds...], [npy seconds...]]."""
    times: list[list[float]] = [[], []]
    for i, record in enumerate(records):
        times[0].append(timed(lambda: writer.write(record)))
        times[1].append(timed(lambda: npy_write(npy_root, first + i, record)))
    return times


def child(args: list[str]) -> None:
    """A writer process: make its records, say ready, write them on 'go', print the seconds."""
    url, npy_root, count, seed, address, key = args[0], Path(args[1]), int(args[2]), int(args[3]), args[4], args[5]
    records = make_records(count, np.random.default_rng(seed))
    writer = Writer(Store.open(url), CoordinatorClient(address, bytes.fromhex(key)))
    print("ready", flush=True)
    sys.stdin.readline()
    times = write_all(npy_root, records, seed * count, writer)
    print(json.dumps(times), flush=True)


def in_processes(url: str, npy_root: Path, n: int, server: CoordinatorServer, processes: int = 2) -> list[list[float]]:
    """`write_all` times of `processes` writer processes writing n / processes records each at once."""
    cmd = [sys.executable, __file__, "--child", url, str(npy_root), str(n // processes)]
    procs = [subprocess.Popen(cmd + [str(k), server.address, server.authkey.hex()],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True) for k in range(processes)]
    for p in procs:
        assert p.stdout.readline().strip() == "ready"
    for p in procs:
        p.stdin.write("go\n")
        p.stdin.flush()
    times: list[list[float]] = [[], []]
    for p in procs:
        for mine, theirs in zip(times, json.loads(p.stdout.readline())):
            mine.extend(theirs)
        p.wait()
    return times


def npy_write(root: Path, i: int, record: dict) -> None:
    folder = root / f"{i:05d}"
    folder.mkdir(parents=True, exist_ok=True)
    for name in NAMES:
        np.save(folder / f"{name}.npy", record[name])


def npy_batch(root: Path, n: int, rng: np.random.Generator) -> dict:
    """A random batch of 8 samples from .npy files, in the tensors a Reader batch has."""
    out = {name: torch.empty((BATCH, H, W, 3), dtype=torch.uint8) for name in ("left", "center", "right")}
    out["disparity"] = torch.empty((BATCH, H, W))
    out["ao"] = torch.empty((BATCH, H, W))
    for j, i in enumerate(rng.integers(n, size=BATCH)):
        for name in NAMES:
            out[name][j].copy_(torch.from_numpy(np.load(root / f"{i:05d}" / f"{name}.npy")))
    return out


def timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def run(n: int, repeats: int, workdir: Path, compression: str, records: list[dict]) -> dict:
    mb = sum(records[0][name].nbytes for name in NAMES) / 1e6
    out: dict = {}
    npy_root = workdir / "npy"
    for writers in (1, 2):
        times: list[list[float]] = [[], []]
        for r in range(repeats):
            url = workdir / f"zarr-{compression}-{writers}-{r}"
            coordinator = Coordinator(BufferConfig(url=str(url), capacity=n, height=H, width=W, min_fill=1,
                                                   compression=compression, seed=0))
            shutil.rmtree(npy_root, ignore_errors=True)
            if writers == 1:
                got = write_all(npy_root, records, 0, Writer(coordinator.store, coordinator))
            else:
                server = CoordinatorServer(coordinator)
                got = in_processes(str(url), npy_root, n, server)
                server.close()
            times[0] += got[0]
            times[1] += got[1]
            if writers == 2 or r < repeats - 1:
                coordinator.close()
                shutil.rmtree(url)
        t_zarr, t_npy = float(np.median(times[0])) / writers, float(np.median(times[1])) / writers
        out[f"write_{writers}w"] = {"samples_per_s": 1 / t_zarr, "MB_per_s": mb / t_zarr,
                                    "npy_MB_per_s": mb / t_npy, "ratio": t_npy / t_zarr}
        if writers == 1:
            out["store_MB"] = sum(f.stat().st_size for f in url.rglob("*") if f.is_file()) / 1e6
            reader = Reader(coordinator.store, coordinator, BATCH, prefetch=0)
            rng = np.random.default_rng(0)
            reader.next_batch(), npy_batch(npy_root, n, rng)  # warm both (page cache, zarr's loop)
            lat_zarr, lat_npy = [], []
            for _ in range(repeats * max(2, n // BATCH)):
                lat_zarr.append(timed(reader.next_batch))
                lat_npy.append(timed(lambda: npy_batch(npy_root, n, rng)))
            best_zarr, best_npy = float(np.percentile(lat_zarr, 25)), float(np.percentile(lat_npy, 25))
            out["read"] = {"samples_per_s": BATCH / best_zarr, "MB_per_s": BATCH * mb / best_zarr,
                           "npy_MB_per_s": BATCH * mb / best_npy, "ratio": best_npy / best_zarr,
                           "batch8_latency_ms": 1000 * float(np.median(lat_zarr)),
                           "npy_batch8_latency_ms": 1000 * float(np.median(lat_npy))}
            prefetching = Reader(coordinator.store, coordinator, BATCH, prefetch=2)
            prefetching.next_batch()
            time.sleep(3 * max(lat_zarr))  # a learner step: meanwhile the next batches are read
            out["read"]["prefetched_batch8_wait_ms"] = 1000 * timed(prefetching.next_batch)
            prefetching.close()
            coordinator.close()
            shutil.rmtree(url)
    shutil.rmtree(npy_root, ignore_errors=True)
    return out


def main() -> None:
    if sys.argv[1:2] == ["--child"]:
        child(sys.argv[2:])
        return
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=16)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--dir", type=Path, default=None, help="where to write (default: a temp dir)")
    args = parser.parse_args()
    workdir = Path(tempfile.mkdtemp(prefix="nsf-bench-buffer-", dir=args.dir))
    try:
        records = make_records(args.samples, np.random.default_rng(0))
        result = {"benchmark": "buffer", "height": H, "width": W, "samples": args.samples,
                  "repeats": args.repeats, "sample_MB": sum(records[0][name].nbytes for name in NAMES) / 1e6}
        for compression in ("lz4", "none"):
            result[compression] = run(args.samples, args.repeats, workdir, compression, records)
        result["peak_rss_MB"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        print(json.dumps(result))
    finally:
        shutil.rmtree(workdir, ignore_errors=True)


if __name__ == "__main__":
    main()
