"""SceneWorker: one scene's renderer yielding gated stereo triplets forever.

A plain object (the Ray job wraps it as an actor): it holds the scene, its renderer (the fitted
NeRF, or the exact ray caster of a procedural scene) and a seeded random generator, and
counts what it rendered and rejected.
"""
from __future__ import annotations

import time
from collections import Counter, deque
from pathlib import Path

import numpy as np

from factory.errors import FactoryError
from factory.scene import Scene
from factory.triplets.config import TripletConfig
from factory.triplets.sampling import sample_row


def open_renderer(scene_root: str | Path, kind: str, device: str = "cpu"):
    """The scene's renderer: ``nerf`` = its fitted NeRF, ``exact`` = the procedural ray caster."""
    if kind == "nerf":
        from factory.nerf import load_nerf
        return load_nerf(scene_root, device)
    if kind == "exact":
        from factory.scenes.synth import SynthRenderer
        return SynthRenderer.from_scene(scene_root)
    raise FactoryError(f"renderer {kind!r}: unknown (use nerf or exact)")


def renderer_files(kind: str) -> tuple[str, ...]:
    """The files of a scene folder (relative paths) that a SceneWorker with renderer `kind`
    reads: what a worker on a machine without the folder must be sent."""
    if kind == "nerf":
        return "scene.json", "fit.json", "nerf/model.pt"
    if kind == "exact":
        return "scene.json", "synth.json"
    raise FactoryError(f"renderer {kind!r}: unknown (use nerf or exact)")


class SceneWorker:
    """Yields triplet records (docs/interfaces.md) of one scene.

    renderer: "nerf", "exact", or an object with the Renderer protocol (render_views, version).
    seed: seeds pose and baseline sampling, so two workers with the same seed, scene and
    renderer yield the same triplets. With ``config.row_views`` > 3 one render yields several
    triplets (a row, factory/triplets/rows.py): they are handed out one per next_triplet call,
    in row order, before the next row is rendered."""

    def __init__(self, scene_root: str | Path, config: TripletConfig, device: str = "cpu",
                 seed: int = 0, renderer="nerf"):
        self.scene = Scene.load(scene_root)
        self.config = config
        self.renderer = open_renderer(scene_root, renderer, device) if isinstance(renderer, str) else renderer
        self.rng = np.random.default_rng(seed)
        self.rendered = 0
        self.rejected: Counter[str] = Counter()
        self.seconds = 0.0          # wall time in next_triplet, rejected attempts included
        self.queue: deque[dict] = deque()   # accepted triplets of the last row not handed out yet

    @property
    def scene_name(self) -> str:
        return self.scene.name

    @property
    def nerf_version(self) -> str:
        return str(self.renderer.version)

    def next_triplet(self) -> dict:
        """The next triplet that passes the quality gate; rejected renders are retried and
        counted by reason. Raises FactoryError after ``config.max_attempts`` rejections in a row."""
        start = time.perf_counter()
        streak: Counter[str] = Counter()
        try:
            while not self.queue and streak.total() < self.config.max_attempts:
                records, reasons = sample_row(self.renderer, self.scene, self.rng, self.config)
                self.queue.extend(records)
                self.rejected.update(reasons)
                streak.update(reasons)
            if self.queue:
                self.rendered += 1
                return self.queue.popleft()
        finally:
            self.seconds += time.perf_counter() - start
        reasons = ", ".join(f"{k}: {v}" for k, v in sorted(streak.items()))
        raise FactoryError(f"scene {self.scene.name!r}: {streak.total()} renders in a row failed the "
                           f"quality gate ({reasons}); check the NeRF fit (nsf scene fit) or lower "
                           f"min_ao_fraction / ao_threshold"
                           + (" / raise max_warp_ratio (0: no photometric check)" if "photometric" in streak else ""))

    def stats(self) -> dict:
        """Plain counters: scene, nerf_version, rendered, rejected {reason: n}, seconds_per_triplet
        (wall time per accepted triplet, rejected renders included)."""
        return {"scene": self.scene.name, "nerf_version": self.nerf_version, "rendered": self.rendered,
                "rejected": dict(self.rejected),
                "seconds_per_triplet": self.seconds / self.rendered if self.rendered else None}
