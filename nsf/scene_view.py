"""How an added scene is shown: the warnings of posing it on stderr, then one summary line."""
from __future__ import annotations

import sys
from pathlib import Path

from factory.scenes.scene_import import AddedScene
from nsf.sizes import format_size


def _size_list(sizes: list[tuple[tuple[int, int], int]]) -> str:
    """'12 at 1008x756, 3 at 756x1008', or 'from WxH to WxH' (by pixels) for more than 4 sizes."""
    if len(sizes) > 4:
        by_pixels = sorted((hw for hw, _ in sizes), key=lambda hw: (hw[0] * hw[1], hw))
        return f"from {format_size(by_pixels[0])} to {format_size(by_pixels[-1])}"
    return ", ".join(f"{n} at {format_size(hw)}" for hw, n in sizes)


def _sizes(count: int) -> str:
    return f"{count} size{'s' * (count > 1)}"


def image_sizes(added: AddedScene) -> str:
    """'N images WxH' (the stored size), or for images of several sizes 'N images of K sizes
    (...)' saying what was done with them: SfM gave each image its own camera, undistortion
    cropped each camera's images to a size of its own (scene.json's sfm.posed_sizes against the
    stored frames), and each image is fitted and rendered at its own size and intrinsics."""
    scene, stored = added.scene, added.scene.sizes
    posed = [((s["height"], s["width"]), s["images"]) for s in (scene.sfm or {}).get("posed_sizes", [])] or stored
    if len(posed) == len(stored) == 1:
        return f"{len(scene.frames)} images {format_size(stored[0][0])}"
    notes = ["SfM: one camera per image"] if len(posed) > 1 and added.kind in ("images", "video") else []
    if posed != stored:
        notes.append(f"undistorted to {_sizes(len(stored))}: {_size_list(stored)}")
    notes.append("each image fitted and rendered at its own size and intrinsics")
    return f"{len(scene.frames)} images of {_sizes(len(posed))} ({_size_list(posed)}; {'; '.join(notes)})"


def show_added(added: AddedScene, source: Path) -> None:
    """Print added's warnings (stderr) and 'scene add: NAME from KIND SOURCE: N images WxH...'
    (image_sizes)."""
    for w in added.warnings:
        print(f"nsf: warning: {w}", file=sys.stderr)
    scene = added.scene
    sfm = (f", registered {scene.sfm['registered']}/{scene.sfm['total']}, "
           f"reprojection error {scene.sfm['reprojection_error_px']:.2f} px") if scene.sfm else ""
    capture = scene.capture or {}
    spread = f", view spread {capture['view_spread_deg']:.0f} deg" if "view_spread_deg" in capture else ""
    print(f"scene add: {added.root.name!r} from {added.kind} {source}: {image_sizes(added)}{sfm}, "
          f"near {scene.near:.3f}, far {scene.far:.3f}, "
          f"capture kind {capture.get('kind', '?')}{spread} -> {added.root}")
