"""`BufferConfig`: where the replay buffer lives, its fixed shape, and how it is sampled."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal


@dataclass
class BufferConfig:
    """One replay buffer.

    url: local directory (default) or fsspec URL (``file://``, ``memory://``, ``s3://``...).
    capacity: number of slots N; height, width: sample size in pixels (fixed per store).
    compression: ``none`` (default: fastest on local disks, benchmarks/buffer.py) or ``lz4``
    (Blosc-LZ4: about 30% fewer bytes, for slow network stores). meta_bytes: bytes per meta row.
    sampler: ``uniform`` over ready slots, ``scene_balanced`` (a scene uniformly, then a slot in
    it) or ``recency`` (weight 2^(-age/recency_half_life), age counted in later inserts).
    min_fill: ready slots needed before any sample. samples_per_insert: target ratio of sampled
    items to inserts (0 disables the ratio limit); spi_error_margin: allowed drift of
    ``samples_per_insert * inserts - samples`` in sampled items, both ways (Reverb's
    error buffer; must be at least (samples_per_insert + batch) / 2 to avoid a stall).
    lease_seconds: a writer's lease deadline; an unfinished lease past it frees its slot.
    snapshot_seconds: period of the msgpack counter snapshot written to the store.
    """

    url: str = "nsf-workspace/buffers/default"
    capacity: int = 1024
    height: int = 384
    width: int = 768
    compression: Literal["lz4", "none"] = "none"
    meta_bytes: int = 4096
    sampler: Literal["uniform", "scene_balanced", "recency"] = "uniform"
    recency_half_life: float = 1000.0
    min_fill: int = 64
    samples_per_insert: float = 0.0
    spi_error_margin: float = 64.0
    lease_seconds: float = 60.0
    snapshot_seconds: float = 10.0
    storage_options: dict = field(default_factory=dict)
    seed: int | None = None

    def __post_init__(self) -> None:
        for name in ("capacity", "height", "width", "meta_bytes"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if self.meta_bytes < 256:
            raise ValueError(f"meta_bytes must be at least 256, got {self.meta_bytes}")
        if self.compression not in ("lz4", "none"):
            raise ValueError(f"compression must be lz4 or none, got {self.compression!r}")
        if self.sampler not in ("uniform", "scene_balanced", "recency"):
            raise ValueError(f"sampler must be uniform, scene_balanced or recency, got {self.sampler!r}")
        if not 0 <= self.min_fill <= self.capacity:
            raise ValueError(f"min_fill must be in [0, capacity={self.capacity}], got {self.min_fill}")
        if self.samples_per_insert < 0 or self.spi_error_margin < 0:
            raise ValueError("samples_per_insert and spi_error_margin must be >= 0")
        if self.lease_seconds <= 0 or self.snapshot_seconds <= 0 or self.recency_half_life <= 0:
            raise ValueError("lease_seconds, snapshot_seconds and recency_half_life must be > 0")
