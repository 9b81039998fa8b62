"""Which space model a scene's NeRF gets, decided in one place from the kind of capture.

Capture kinds (recorded in scene.json's ``capture`` by `nsf scene add`, or read off the scene):
- ``procedural``: a bounded room made by ``factory.synth`` (its folder has synth.json);
- ``forward``: a forward-facing capture (LLFF-like: every camera looks within
  FORWARD_SPREAD_DEG of the mean viewing direction), e.g. fern;
- ``inward``: cameras that look from many directions (around an object, along a facade
  turning, a 360 walk), e.g. the Strecha scenes.

A NeRF config whose ``render.contraction``, ``render.bound``, ``render.background``,
``encoder.resolution``, ``fit.grow_from``, ``fit.distortion``, ``fit.depth`` or ``fit.exposure`` is ``auto``
(the tiny and cpu presets' render settings, the cpu preset's grid and loss weights) takes that setting
from SPACE of the scene's kind at fit time; any other value (a preset's or the user's
``--set``) is kept. Real captures are unbounded (their background
reaches far beyond the cameras). An inward capture gets the L-inf contraction beyond a unit
cube and a background that depends on the view direction; a forward-facing one the normalized
device coordinates of its mean camera (factory/nerf/space.py), which spend the field's cells on
what the cameras see instead of on space around and behind them, and a black background: NDC
already reaches infinity, so whatever a ray sees must be in the field, and with a learnt
background fern's far wall stayed half transparent, painted by the background, with streaky
depth. Real captures get a grid of 256 cells across: the contracted cube gives the region the
cameras circle only its inner half, and in NDC 256 cells sharpen fern's fronds. A forward
capture's grid is fitted coarse to fine from 64 (fit.grow_at; +0.5 dB on fern over 256 from
the start); the inward Strecha scenes lost 1-1.6 dB grown that way, so inward captures start at
256. An inward capture's distortion loss weighs 5x the others' (0.05): it concentrates each
ray's weight, so entry-P10's window panes, rendered as holes behind the facade that its own side
views did not explain, turn transparent (low AO) instead; paired with 0.01 on the five inward
captures, the photometric gate kept 95 of 100 job renders against 85 (entry-P10 17 against 10),
triplets rendered 1.3-2x faster, held-out PSNR moved -0.3 to +0.2 dB; on fern (forward) it
lost 0.45 dB. An inward capture's fit also follows the depth of its own sparse points
(``fit.depth`` 0.1, factory/nerf/depth_prior.py): at 5 minutes entry-P10 gained 1.8-2.0 dB
of held-out PSNR and kept all 20 job renders (its façade and glass pinned), the other inward
captures moved -0.1 to +0.4 dB; fern lost 0.9 dB with it in one run (638 steps, against
810-954 in runs without it; part of that was the machine's speed that run), so forward
captures fit without. An inward capture's photos each get their own exposure while fitting
(``fit.exposure``, factory/nerf/exposure.py): Strecha's photos differ in exposure, and a field
without it paints that into view-dependent colour, so that a side view rendered a baseline away
came out up to 11 levels darker than its center (castle-P30); with it, castle-P30's job renders
at 5 minutes fell from a median warp ratio of 0.118 (worst 0.252) to 0.081 (0.151). Its raw
held-out PSNR falls (a held-out photo's exposure is no longer guessed from its neighbours'),
the exposure-matched one does not. Forward captures fit without it: fern's photos differ
little in brightness (means 127-136 levels, against castle-P30's 83-114), and it was not
measured there. Procedural rooms are closed: no contraction, a slightly larger cube, 128
cells from the start (256 cost a third of the steps and bought nothing; growing to 128 lost 0.5 dB), and a
random background colour while fitting so that every surface becomes opaque.
The view count does not change the space model: at 8 training views a depth weight of 0.5
instead of 0.1 helped one of three Strecha captures (castle-P19) and cost another (fountain-P11),
so few-view captures keep their kind's settings ("Few-view captures" in the figures).
Figures: benchmarks/README.md.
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
