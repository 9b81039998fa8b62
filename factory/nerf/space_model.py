"""Which space model a scene's NeRF gets, decided in one place from the kind of capture.

Capture kinds (recorded in scene.json's ``capture`` by `nsf scene add`, or read off the scene):
- ``procedural``: a bounded room made by ``factory.scenes.synth`` (its folder has synth.json);
- ``forward``: a forward-facing capture (LLFF-like: every camera looks within
  FORWARD_SPREAD_DEG of the mean viewing direction), e.g. fern;
- ``inward``: cameras that look from many directions (around an object, along a facade
  turning, a 360 walk), e.g. the Strecha scenes.

A NeRF config whose ``render.contraction``, ``render.bound``, ``render.background``,
``encoder.resolution``, ``fit.grow_from``, ``fit.distortion``, ``fit.depth`` or ``fit.exposure`` is ``auto``
(the tiny and cpu presets' render settings, the cpu preset's grid and loss weights) takes that setting
from SPACE of the scene's kind at fit time; any other value (a preset's or the user's
``--set``) is kept.

Why each kind gets what it gets (the measurements: benchmarks/README.md, "The space model per
capture kind, in short"):
- Real captures are unbounded (their background reaches far beyond the cameras). An inward
  capture gets the L-inf contraction beyond a unit cube and a background that depends on the
  view direction; a forward-facing one the normalized device coordinates of its mean camera
  (factory/nerf/space.py), which spend the field's cells on what the cameras see instead of on
  space around and behind them, and a black background: NDC already reaches infinity, so
  whatever a ray sees must be in the field (a learnt background paints over far surfaces).
- Real captures get a grid of 256 cells across: the contracted cube gives the region the
  cameras circle only its inner half. A forward capture's grid is fitted coarse to fine from 64
  (fit.grow_at); growing cost the inward captures PSNR, so theirs starts at 256.
- An inward capture's distortion loss weighs 5x the others': it concentrates each ray's weight,
  so surfaces its own views do not explain (window panes) turn transparent instead of floating
  as holes behind the facade. Its fit also follows the depth of its own sparse points
  (``fit.depth``, factory/nerf/depth_prior.py), which pins facades and glass, and its photos each
  get their own exposure (``fit.exposure``, factory/nerf/exposure.py): photos that differ in
  exposure are otherwise painted into view-dependent colour, and side views rendered a baseline
  away come out darker than their center. Forward captures fit without the three: the
  distortion weight and the depth loss cost fern PSNR, and its photos differ little in exposure.
- Procedural rooms are closed: no contraction, a slightly larger cube, a grid of 128 cells from
  the start, and a random background colour while fitting so that every surface becomes opaque.
- The view count does not change the space model: few-view captures keep their kind's settings.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from factory.errors import FactoryError

KINDS = ("procedural", "forward", "inward")
FORWARD_SPREAD_DEG = 50.0      # largest angle of a camera's viewing direction from the mean one
AUTO = "auto"
SPACE = {
    "procedural": {"contraction": False, "bound": 1.1, "background": "random", "resolution": 128, "grow_from": 0,
                   "distortion": 0.01, "depth": 0.0, "exposure": False},
    "forward": {"contraction": "ndc", "bound": 1.0, "background": "black", "resolution": 256, "grow_from": 64,
                "distortion": 0.01, "depth": 0.0, "exposure": False},
    "inward": {"contraction": True, "bound": 1.0, "background": "dir", "resolution": 256, "grow_from": 0,
               "distortion": 0.05, "depth": 0.1, "exposure": True},
}
SECTION = {"contraction": "render", "bound": "render", "background": "render", "resolution": "encoder",
           "grow_from": "fit", "distortion": "fit", "depth": "fit", "exposure": "fit"}


def view_spread_deg(cam_from_world: np.ndarray) -> float:
    """Largest angle in degrees between a camera's viewing direction (its +z axis in the world,
    the third row of R for x_cam = R x_world + t) and the mean direction. cam_from_world [N,3,4]."""
    z = np.asarray(cam_from_world, np.float64)[:, 2, :3]                     # [N,3] unit rows
    mean = z.sum(axis=0)
    norm = np.linalg.norm(mean)
    if norm < 1e-9:
        return 180.0
    cosines = np.clip(z @ (mean / norm), -1.0, 1.0)
    return float(np.degrees(np.arccos(cosines.min())))


def kind_from_poses(cam_from_world: np.ndarray) -> dict:
    """{"kind": forward | inward, "view_spread_deg"} of a real capture's cameras [N,3,4]."""
    spread = view_spread_deg(cam_from_world)
    return {"kind": "forward" if spread <= FORWARD_SPREAD_DEG else "inward", "view_spread_deg": round(spread, 2)}


def check_kind(kind: str) -> str:
    if kind not in KINDS:
        raise FactoryError(f"capture kind {kind!r}: unknown; use one of {', '.join(KINDS)}")
    return kind


def capture_kind(scene_root: str | Path) -> dict:
    """The scene's capture record {"kind", "decided_by", ...}: scene.json's ``capture`` when
    `nsf scene add` recorded one, else procedural for a synth scene, else read off its poses."""
    from factory.scene import Scene
    root = Path(scene_root)
    scene = Scene.load(root)
    if scene.capture and scene.capture.get("kind"):
        return {**scene.capture, "kind": check_kind(scene.capture["kind"]), "decided_by": "scene.json"}
    if (root / "synth.json").is_file():
        return {"kind": "procedural", "decided_by": "synth.json"}
    return {**kind_from_poses(scene.poses), "decided_by": "poses"}


def resolve_space(config, kind: str):
    """A NerfConfig with its ``auto`` space settings taken from SPACE[kind] -> (config, record
    {"kind", setting: value, "auto": [the settings taken from the kind]})."""
    chosen = SPACE[check_kind(kind)]
    auto = unresolved(config)
    sections = {name: dataclasses.replace(getattr(config, name), **{key: chosen[key] for key in auto
                                                                      if SECTION[key] == name})
                for name in set(SECTION.values())}
    resolved = dataclasses.replace(config, **sections)
    record = {"kind": kind, **{key: getattr(getattr(resolved, SECTION[key]), key) for key in chosen}, "auto": auto}
    return resolved, record


def unresolved(config) -> list[str]:
    """The space settings of a NerfConfig still ``auto`` (a model cannot be built with them)."""
    return [key for key, section in SECTION.items() if getattr(getattr(config, section), key) == AUTO]
