"""Seconds to open a large replay buffer (its index rebuilt from the meta rows), with and
without the row digest and as before, in one run; prints one JSON line.

A buffer of --capacity slots (100,000) of 8x8 samples is filled by a Writer through a
Coordinator (real rows: summary histograms, checksums) up to each count of --rows in turn;
at each, once every row is older than the digest's margin (`buffer.digest.MARGIN_NS`), the
digest is rewritten (`digest_write_s`: `buffer.digest.refresh`, what a closing coordinator
does; `from_digest`: the rows it then vouches for), and `open_s` is Store.open +
`buffer.rebuild.rebuild` (what `nsf stats`, `nsf train` and a coordinator do on open:
damaged-slot scan, one-pass index), the median of --repeats with the page cache warm;
`open_no_digest_s` the same with the digest moved aside (every row read and decoded), and
`old_meta_read_s` the read the rebuild made before the one-pass index: zarr's
indexing of the whole meta array (`store.meta[:]`) and a decode per row (once; the old
rebuild then also restored slot by slot, so the old open took longer still). The sample size
does not matter: the open reads meta rows and lists chunk names only. load_1min: the
machine's 1-minute load average as the run ends (the figures scale with it on busy cores).
Usage: python benchmarks/buffer_open.py [--capacity N] [--rows 1000,100000] [--repeats R] [--dir D] [--quick]
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

# benchmarks/buffer.py is named like the package: import the package from the repository root.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE] + [str(_HERE.parent)]

import numpy as np  # noqa: E402

from buffer import BufferConfig, Coordinator, Store, Writer  # noqa: E402
from buffer.check import token_record  # noqa: E402
from buffer.digest import GROUP, MARGIN_NS, held_rows, refresh  # noqa: E402
from buffer.rebuild import rebuild  # noqa: E402
from buffer.store import decode_row  # noqa: E402

SIDE = 8


def fill(url: str, capacity: int, start: int, stop: int) -> float:
    """Commit samples start..stop-1 (slots in order, 30 scenes) into the buffer at url; seconds taken."""
    t0 = time.perf_counter()
    coordinator = Coordinator(BufferConfig(url=url, capacity=capacity, height=SIDE, width=SIDE, min_fill=0))
    writer = Writer(coordinator.store, coordinator)
    record = token_record(1, "s0", SIDE, SIDE)
    for i in range(start, stop):
        record["meta"]["scene"] = f"s{i % 30}"
        writer.write(record)
    coordinator.close()
    return time.perf_counter() - t0


def open_seconds(url: str) -> tuple[float, int]:
    """Seconds of Store.open + rebuild, and the ready slots the index holds."""
    t0 = time.perf_counter()
    index, _ = rebuild(Store.open(url, read_only=True))
    return time.perf_counter() - t0, index.count("ready")


def median_open_seconds(url: str, repeats: int, rows: int) -> float:
    """The median of `repeats` `open_seconds` after one that warms the page cache."""
    open_seconds(url)
    runs = [open_seconds(url) for _ in range(repeats)]
    assert all(ready == rows for _, ready in runs), runs
    return round(float(np.median([s for s, _ in runs])), 3)


def digest_seconds(url: str) -> tuple[float, int]:
    """Seconds to rewrite the digest once every row is older than its margin, and the rows it vouches for."""
    time.sleep(MARGIN_NS / 1e9 + 0.1)
    t0 = time.perf_counter()
    refresh(Store.open(url))
    seconds = time.perf_counter() - t0
    return seconds, held_rows(Store.open(url, read_only=True)).from_digest


def old_read_seconds(url: str) -> float:
    """Seconds of the meta-row read the rebuild made before: zarr's indexing of the meta array, a decode per row."""
    t0 = time.perf_counter()
    store = Store.open(url, read_only=True)
    for row in store.meta[:]:
        try:
            decode_row(row)
        except Exception:  # noqa: BLE001 - as the old read: a corrupt row is counted, not raised
            pass
    return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--capacity", type=int, default=100_000)
    parser.add_argument("--rows", default="1000,100000", help="committed rows to measure at, comma-separated")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--dir", type=Path, default=None, help="where to write (default: a temp dir)")
    parser.add_argument("--quick", action="store_true", help="a small run: 2,000 slots, 10 and 500 rows, 1 repeat")
    args = parser.parse_args()
    if args.quick:
        args.capacity, args.rows, args.repeats = 2000, "10,500", 1
    counts = sorted(int(n) for n in args.rows.split(","))
    if counts[-1] > args.capacity:
        raise SystemExit(f"--rows {counts[-1]} exceeds --capacity {args.capacity}")
    workdir = Path(tempfile.mkdtemp(prefix="nsf-bench-open-", dir=args.dir))
    url = str(workdir / "buf")
    try:
        points, done = [], 0
        for n in counts:
            write_s = fill(url, args.capacity, done, n)
            done = n
            digest_s, vouched = digest_seconds(url)
            open_s = median_open_seconds(url, args.repeats, n)
            shutil.move(str(Path(url) / GROUP), str(workdir / GROUP))  # aside: every row read
            open_no_digest_s = median_open_seconds(url, args.repeats, n)
            shutil.move(str(workdir / GROUP), str(Path(url) / GROUP))
            points.append({"rows": n, "write_s": round(write_s, 2), "digest_write_s": round(digest_s, 3),
                           "from_digest": vouched, "open_s": open_s, "open_no_digest_s": open_no_digest_s,
                           "old_meta_read_s": round(old_read_seconds(url), 3)})
        print(json.dumps({"benchmark": "buffer_open", "capacity": args.capacity, "sample": f"{SIDE}x{SIDE}",
                          "repeats": args.repeats, "points": points, "cpus": os.cpu_count(),
                          "load_1min": round(os.getloadavg()[0], 2)}))
    finally:
        shutil.rmtree(workdir, ignore_errors=True)


if __name__ == "__main__":
    main()
