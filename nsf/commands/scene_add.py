"""`nsf scene add`: add a capture (image folder, video, transforms.json, LLFF folder or COLMAP model) as a posed scene.

The scene is built in a hidden temporary folder next to the others and moved into
``WORKSPACE/scenes/NAME`` only when complete, so a failed add leaves an existing scene as it was.
"""
from __future__ import annotations

import shutil
import sys
import tempfile
from pathlib import Path

from nsf.sizes import format_size

HELP = "add a capture (image folder, video, transforms.json, LLFF folder or COLMAP model) as a posed scene"


def add_arguments(parser) -> None:
    parser.add_argument("source", type=Path,
                        help="image folder, video file, transforms.json (or its folder), LLFF folder "
                             "(poses_bounds.npy) or COLMAP sparse model folder")
    parser.add_argument("--name", required=True, help="scene name (folder WORKSPACE/scenes/NAME)")
    parser.add_argument("--downscale", type=int, default=1, metavar="K", help="divide image width and height by K (default 1)")
    parser.add_argument("--max-images", type=int, default=None, metavar="M",
                        help="keep at most M evenly spaced images (default: all; 100 frames of a video)")
    parser.add_argument("--camera-model", default="SIMPLE_RADIAL", metavar="MODEL",
                        help="COLMAP camera model for SfM, e.g. SIMPLE_RADIAL, OPENCV, PINHOLE (default SIMPLE_RADIAL)")
    parser.add_argument("--force", action="store_true", help="replace an existing scene of that name")


def detect_kind(source: Path) -> str:
    """Which kind of capture source is: images, video, transforms, llff or colmap."""
    from factory.errors import FactoryError
    from factory.importers import find_model
    from factory.video import VIDEO_SUFFIXES

    if not source.exists():
        raise FactoryError(f"{source}: no such file or folder")
    if source.is_file():
        if source.suffix.lower() == ".json":
            return "transforms"
        if source.suffix.lower() in VIDEO_SUFFIXES:
            return "video"
        raise FactoryError(f"{source}: not a video ({', '.join(VIDEO_SUFFIXES)}) nor a transforms.json; "
                           f"give a folder of images instead")
    if (source / "poses_bounds.npy").is_file():
        return "llff"
    if (source / "transforms.json").is_file():
        return "transforms"
    if find_model(source) is not None:
        return "colmap"
    return "images"


def _photo_folder(source: Path) -> Path:
    """source, or its images/ subfolder when source holds no photos but that folder does."""
    from factory.images import IMAGE_SUFFIXES
    has_photos = any(p.suffix.lower() in IMAGE_SUFFIXES for p in source.iterdir())
    return source / "images" if not has_photos and (source / "images").is_dir() else source


def build(kind: str, source: Path, root: Path, args) -> tuple[object, list[str]]:
    """Build the scene of source in root (work files under root/.work); -> (Scene, warnings)."""
    from factory import capture, importers

    work = root / ".work"
    config = capture.SfmConfig(camera_model=capture.check_camera_model(args.camera_model))
    if kind == "images":
        return capture.pose_image_folder(_photo_folder(source), root, args.name, work, args.downscale,
                                         args.max_images, config)
    if kind == "video":
        return capture.pose_video(source, root, args.name, work, args.downscale, args.max_images or 100, config)
    if kind == "transforms":
        path = source if source.is_file() else source / "transforms.json"
        return importers.import_transforms(path, root, args.name, args.downscale, args.max_images), []
    if kind == "llff":
        return importers.import_llff(source, root, args.name, args.downscale, args.max_images), []
    return importers.import_colmap(source, root, args.name, work, args.downscale), []


def _move_into_place(tmp: Path, target: Path) -> None:
    """Replace target by tmp; the old scene is deleted only once the new one is in place."""
    old = None
    if target.exists():
        old = target.with_name(f".old-{target.name}-{tmp.name}")
        target.rename(old)
    tmp.rename(target)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def run(args) -> int:
    from factory.errors import FactoryError
    from factory.images import check_downscale, check_max_images

    check_downscale(args.downscale)
    check_max_images(args.max_images)
    if not args.name or "/" in args.name or args.name.startswith("."):
        raise FactoryError(f"--name {args.name!r}: use a plain folder name (no '/', not starting with '.')")
    scenes = args.workspace / "scenes"
    target = scenes / args.name
    if target.exists() and not args.force:
        raise FactoryError(f"{target}: scene {args.name!r} exists; pass --force to replace it or choose another --name")
    source = args.source.expanduser()
    kind = detect_kind(source)
    scenes.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".tmp-{args.name}-", dir=scenes))
    tmp.chmod(0o755)                                   # mkdtemp makes it private
    try:
        scene, warnings = build(kind, source.resolve(), tmp, args)
        shutil.rmtree(tmp / ".work", ignore_errors=True)
        _move_into_place(tmp, target)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    for w in warnings:
        print(f"nsf: warning: {w}", file=sys.stderr)
    f0 = scene.frames[0]
    sfm = (f", registered {scene.sfm['registered']}/{scene.sfm['total']}, "
           f"reprojection error {scene.sfm['reprojection_error_px']:.2f} px") if scene.sfm else ""
    print(f"scene add: {args.name!r} from {kind} {source}: {len(scene.frames)} images "
          f"{format_size((f0.height, f0.width))}{sfm}, near {scene.near:.3f}, far {scene.far:.3f} -> {target}")
    return 0
