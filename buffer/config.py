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
    A field's ``range`` metadata is the interval of values the config loader accepts.
    """

    url: str = "nsf-workspace/buffers/default"
    capacity: int = field(default=1024, metadata={"range": "[1, inf)"})
    height: int = field(default=384, metadata={"range": "[1, inf)"})
    width: int = field(default=768, metadata={"range": "[1, inf)"})
    compression: Literal["lz4", "none"] = "none"
    meta_bytes: int = field(default=4096, metadata={"range": "[256, inf)"})
    sampler: Literal["uniform", "scene_balanced", "recency"] = "uniform"
    recency_half_life: float = field(default=1000.0, metadata={"range": "(0, inf)"})
    min_fill: int = field(default=64, metadata={"range": "[0, inf)"})
    samples_per_insert: float = field(default=0.0, metadata={"range": "[0, inf)"})
    spi_error_margin: float = field(default=64.0, metadata={"range": "[0, inf)"})
    lease_seconds: float = field(default=60.0, metadata={"range": "(0, inf)"})
    snapshot_seconds: float = field(default=10.0, metadata={"range": "(0, inf)"})
    storage_options: dict = field(default_factory=dict)
    seed: int | None = None

    def __post_init__(self) -> None:
        """The check across fields (the loader checks each field's type, choices and range)."""
        if self.min_fill > self.capacity:
            raise ValueError(f"min_fill must be in [0, capacity={self.capacity}], got {self.min_fill}")
