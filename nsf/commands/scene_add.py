"""`nsf scene add`: add a capture (image folder, video, transforms.json, LLFF folder, cameras.json of
known cameras or COLMAP model) as a posed scene.

The work is `factory.scenes.scene_import.add_scene`: the scene is built in a hidden temporary folder
next to the others and moved into ``WORKSPACE/scenes/NAME`` only when complete, so a failed add
leaves an existing scene as it was.
"""
from __future__ import annotations

from pathlib import Path

HELP = ("add a capture (image folder, video, transforms.json, LLFF folder, cameras.json or COLMAP model) "
        "as a posed scene")


def add_arguments(parser) -> None:
    parser.add_argument("source", type=Path,
                        help="image folder, video file, transforms.json (or its folder), LLFF folder "
                             "(poses_bounds.npy), cameras.json of known cameras (or its folder: per image "
                             "K, R_cam_to_world, C, width, height, OpenCV axes) or COLMAP sparse model folder")
    parser.add_argument("--name", required=True, help="scene name (folder WORKSPACE/scenes/NAME)")
    parser.add_argument("--downscale", type=int, metavar="K", help="divide image width and height by K (default 1)")
    parser.add_argument("--max-images", type=int, default=None, metavar="M",
                        help="keep at most M evenly spaced images (default: all; 100 frames of a video)")
    parser.add_argument("--camera-model", metavar="MODEL",
                        help="COLMAP camera model for SfM, e.g. SIMPLE_RADIAL, OPENCV, PINHOLE (default SIMPLE_RADIAL)")
    parser.add_argument("--force", action="store_true", help="replace an existing scene of that name")
    parser.add_argument("--kind", choices=("procedural", "forward", "inward"), default=None,
                        help="the capture kind, which picks the NeRF's space model (default: read off the poses: "
                             "forward-facing or inward; procedural: a closed room, bounded space)")


def run(args) -> int:
    from factory.scenes.scene_import import ImportOptions, add_scene
    from nsf.scene_view import show_added

    given = {"downscale": args.downscale, "max_images": args.max_images, "camera_model": args.camera_model}
    options = ImportOptions(force=args.force, kind=args.kind, **{k: v for k, v in given.items() if v is not None})
    added = add_scene(args.source, args.workspace / "scenes", args.name, options)
    show_added(added, args.source.expanduser())
    return 0
