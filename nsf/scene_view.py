"""How an added scene is shown: the warnings of posing it on stderr, then one summary line."""
from __future__ import annotations

import sys
from pathlib import Path

from factory.scene_import import AddedScene
from nsf.sizes import format_size


def show_added(added: AddedScene, source: Path) -> None:
    """Print added's warnings (stderr) and 'scene add: NAME from KIND SOURCE: N images WxH...'."""
    for w in added.warnings:
        print(f"nsf: warning: {w}", file=sys.stderr)
    scene = added.scene
    f0 = scene.frames[0]
    sfm = (f", registered {scene.sfm['registered']}/{scene.sfm['total']}, "
           f"reprojection error {scene.sfm['reprojection_error_px']:.2f} px") if scene.sfm else ""
    capture = scene.capture or {}
    spread = f", view spread {capture['view_spread_deg']:.0f} deg" if "view_spread_deg" in capture else ""
    print(f"scene add: {added.root.name!r} from {added.kind} {source}: {len(scene.frames)} images "
          f"{format_size((f0.height, f0.width))}{sfm}, near {scene.near:.3f}, far {scene.far:.3f}, "
          f"capture kind {capture.get('kind', '?')}{spread} -> {added.root}")
