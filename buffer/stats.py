"""Buffer statistics: counters kept by the coordinator, per-sample summaries made by writers,
and the `stats()` dict (the shape `nsf stats --json` prints). An index and its counters rebuilt
from a store on disk: `buffer.rebuild`.

Histograms: disparity in pixels over `DISPARITY_EDGES` (values above the last edge land in
the last bin), AO over `AO_EDGES` in [0, 1]. Times are unix seconds, rates per second.
"""
from __future__ import annotations

import time

import numpy as np

from buffer.index import READY, WRITING, Index

DISPARITY_EDGES = np.linspace(0.0, 256.0, 65)
AO_EDGES = np.linspace(0.0, 1.0, 21)
HISTORY_POINTS = 512
RATE_WINDOW = 60.0
HIST_STRIDE = 4
_COUNTERS = ("inserts", "samples", "leases", "expired_leases", "aborted", "rejected", "failed_validation",
             "overwritten_reads", "corrupt_rows", "bytes_written", "insert_blocked_seconds",
             "sample_blocked_seconds", "age_sum", "age_count", "age_max", "uses_sum", "evicted")


def _hist(values: np.ndarray, edges: np.ndarray) -> list[int]:
    """Counts over uniform `edges`; values outside (infinities included) land in the first /
    last bin, NaN nowhere. One float32 copy of `values`, quantized in place to uint8 bins."""
    bins = len(edges) - 1
    scaled = values.astype(np.float32)  # [h, w]
    scaled -= np.float32(edges[0])
    scaled *= np.float32(bins / (edges[-1] - edges[0]))
    nan = np.count_nonzero(np.isnan(scaled))
    np.fmax(scaled, 0, out=scaled)  # fmax / fmin put NaN on the bound: taken out of bin 0 below
    np.fmin(scaled, bins - 1, out=scaled)
    counts = np.bincount(scaled.astype(np.uint8).ravel(), minlength=bins)
    counts[0] -= nan
    return counts.tolist()


def sample_summary(arrays: dict[str, np.ndarray], nbytes: int, render_seconds: float = 0.0) -> dict:
    """What a writer reports at commit (and stores in the meta row): byte count and histograms
    of disparity and AO over every `HIST_STRIDE`-th pixel in x and y, to keep it cheap (a
    sixteenth of a 768x384 sample is still 18432 pixels per histogram)."""
    grid = (slice(None, None, HIST_STRIDE), slice(None, None, HIST_STRIDE))
    return {"bytes": int(nbytes), "render_seconds": float(render_seconds),
            "disparity_hist": _hist(arrays["disparity"][grid], DISPARITY_EDGES),
            "ao_hist": _hist(arrays["ao"][grid], AO_EDGES)}


class Counters:
    """Monotonic counters of one buffer (restored from the store's snapshot on reopen)."""

    def __init__(self, history_seconds: float = 10.0, now: float | None = None) -> None:
        self.started = time.time() if now is None else now
        self.values: dict[str, float] = {name: 0 for name in _COUNTERS}
        self.scenes: dict[str, dict[str, float]] = {}
        self.rejections: dict[str, dict[str, int]] = {}  # scene -> reason -> refused records
        self.damage: dict[str, int] = {}  # `buffer.verify` problem -> damaged slots found by the last rebuild
        self.history: list[list[float]] = []
        self.history_seconds = history_seconds

    def add(self, name: str, amount: float = 1, scene: str | None = None) -> None:
        self.values[name] += amount
        if scene is not None:
            per = self.scenes.setdefault(scene, {"inserts": 0, "samples": 0, "rejected": 0, "bytes": 0})
            key = {"inserts": "inserts", "samples": "samples", "rejected": "rejected", "bytes_written": "bytes"}[name]
            per[key] += amount

    def rejected(self, scene: str, reason: str, count: int) -> None:
        self.add("rejected", count, scene=scene)
        per = self.rejections.setdefault(scene, {})
        per[reason] = per.get(reason, 0) + count

    def sampled(self, ages: list[float]) -> None:
        if ages:
            self.values["age_sum"] += sum(ages)
            self.values["age_count"] += len(ages)
            self.values["age_max"] = max(self.values["age_max"], max(ages))

    def evicted(self, uses: int) -> None:
        self.values["uses_sum"] += uses
        self.values["evicted"] += 1

    def tick(self, now: float, ready: int) -> None:
        """Append a [time, ready, inserts, samples] history point every `history_seconds`."""
        if not self.history or now - self.history[-1][0] >= self.history_seconds:
            self.history.append([now, ready, self.values["inserts"], self.values["samples"]])
            del self.history[:-HISTORY_POINTS]

    def to_snapshot(self, now: float, next_version: int) -> dict:
        return {"time": now, "started": self.started, "next_version": next_version, "values": dict(self.values),
                "scenes": {k: dict(v) for k, v in self.scenes.items()}, "history": [list(p) for p in self.history],
                "rejections": {k: dict(v) for k, v in self.rejections.items()}}

    @classmethod
    def from_snapshot(cls, snapshot: dict | None, history_seconds: float = 10.0,
                      now: float | None = None) -> "Counters":
        """Counters of `snapshot`; without one they start at `now` (unix seconds; None: time.time())."""
        counters = cls(history_seconds, now)
        if snapshot:
            counters.started = float(snapshot.get("started", counters.started))
            for name, value in (snapshot.get("values") or {}).items():
                if name in counters.values:
                    counters.values[name] = value
            counters.scenes = {k: dict(v) for k, v in (snapshot.get("scenes") or {}).items()}
            counters.rejections = {k: dict(v) for k, v in (snapshot.get("rejections") or {}).items()}
            counters.history = [list(p) for p in snapshot.get("history") or []]
        return counters


def _rates(counters: Counters, now: float) -> tuple[float, float]:
    """Insert and sample rates (per second) since the oldest history point of the last
    RATE_WINDOW seconds, or since the start when that point is under a second old."""
    t0, i0, s0 = counters.started, 0.0, 0.0
    for t, _, inserts, samples in counters.history:
        if now - t <= RATE_WINDOW:
            if now - t >= 1.0:
                t0, i0, s0 = t, inserts, samples
            break
    dt = now - t0
    if dt <= 0:
        return 0.0, 0.0
    return (counters.values["inserts"] - i0) / dt, (counters.values["samples"] - s0) / dt


def _reasons(rejections: dict[str, dict[str, int]]) -> dict[str, int]:
    """Refused records per reason, summed over scenes."""
    total: dict[str, int] = {}
    for per in rejections.values():
        for reason, n in per.items():
            total[reason] = total.get(reason, 0) + n
    return dict(sorted(total.items()))


def summarize(index: Index, counters: Counters, store_info: dict, target_spi: float, now: float) -> dict:
    """The `stats()` dict: top level capacity, ready, inserts, samples, samples_per_insert, scenes..."""
    v = counters.values
    ready = index.count(READY)
    counts = index.scene_counts()
    scenes: dict[str, dict] = {}
    for name in sorted(set(counts) | set(counters.scenes)):
        per = counters.scenes.get(name, {})
        disparity, ao = index.ready_hists(name) or (np.zeros(len(DISPARITY_EDGES) - 1, np.int64),
                                                    np.zeros(len(AO_EDGES) - 1, np.int64))
        centers = (DISPARITY_EDGES[:-1] + DISPARITY_EDGES[1:]) / 2
        scenes[name] = {"count": counts.get(name, 0), "share": counts.get(name, 0) / ready if ready else 0.0,
                        "inserts": int(per.get("inserts", 0)), "samples": int(per.get("samples", 0)),
                        "rejected": int(per.get("rejected", 0)),
                        "rejected_reasons": dict(sorted(counters.rejections.get(name, {}).items())),
                        "bytes_written": int(per.get("bytes", 0)),
                        "mean_disparity": float((disparity * centers).sum() / disparity.sum()) if disparity.sum() else 0.0,
                        "disparity_hist": disparity.tolist(), "ao_hist": ao.tolist()}
    insert_rate, sample_rate = _rates(counters, now)
    return {
        **store_info,
        "time": now,
        "uptime": now - counters.started,
        "ready": ready,
        "writing": index.count(WRITING),
        "free": store_info["capacity"] - ready - index.count(WRITING),
        "fill": ready / store_info["capacity"],
        "inserts": int(v["inserts"]),
        "samples": int(v["samples"]),
        "samples_per_insert": v["samples"] / v["inserts"] if v["inserts"] else 0.0,
        "target_samples_per_insert": target_spi,
        "insert_rate": insert_rate,
        "sample_rate": sample_rate,
        "sample_age": {"mean": v["age_sum"] / v["age_count"] if v["age_count"] else 0.0, "max": v["age_max"]},
        "uses_before_eviction": {"mean": v["uses_sum"] / v["evicted"] if v["evicted"] else 0.0,
                                 "evicted": int(v["evicted"])},
        "leases": int(v["leases"]), "expired_leases": int(v["expired_leases"]), "aborted": int(v["aborted"]),
        "rejected": int(v["rejected"]), "rejected_reasons": _reasons(counters.rejections),
        "failed_validation": int(v["failed_validation"]),
        "quarantined": sorted(index.quarantined),
        "overwritten_reads": int(v["overwritten_reads"]), "corrupt_rows": int(v["corrupt_rows"]),
        "corrupt_reasons": dict(counters.damage),
        "bytes_written": int(v["bytes_written"]),
        "blocked_seconds": {"insert": v["insert_blocked_seconds"], "sample": v["sample_blocked_seconds"]},
        "histogram_edges": {"disparity": DISPARITY_EDGES.tolist(), "ao": AO_EDGES.tolist()},
        "scenes": scenes,
        "history": [list(p) for p in counters.history],
    }
