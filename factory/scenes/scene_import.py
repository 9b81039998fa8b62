"""A capture (image folder, video, transforms.json, LLFF folder, cameras.json of known cameras or
COLMAP model) -> a posed scene in a scenes folder, the one code path of `nsf scene add`, the
job's capture entries and the demo.

The scene is built in a hidden temporary folder next to the others (``.tmp-NAME-*``) and moved
into ``SCENES/NAME`` only when complete, so a failed import leaves an existing scene as it was.
"""
from __future__ import annotations

import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

from factory.scenes import capture, importers
from factory.errors import FactoryError
from factory.scenes.images import IMAGE_SUFFIXES, check_downscale, check_max_images
from factory.nerf.space_model import check_kind, kind_from_poses
from factory.scene import Scene
from factory.scenes.video import VIDEO_SUFFIXES

VIDEO_FRAMES = 100                      # frames kept from a video when max_images is not given
ADVISED_IMAGES = 30     # fewer posed images than this (the README's advice: 30-150) earn a warning


def few_images_warning(scene: Scene, kind: str | None) -> list[str]:
    """[the warning] when a capture posed fewer than ADVISED_IMAGES images, else []. A NeRF of a
    few views fits those views far better than the viewpoints between them, where its triplets
    are rendered (the held-out PSNR of `nsf scene fit` shows the gap). Not for a scene given as
    procedural: a synthetic room whose views cover it by construction."""
    n = len(scene.frames)
    if n >= ADVISED_IMAGES or kind == "procedural":
        return []
    return [f"{n} posed images, fewer than the {ADVISED_IMAGES}-150 advised: a NeRF of few views renders new "
            f"viewpoints poorly (see the held-out PSNR of `nsf scene fit`); add overlapping photos"]


@dataclass(frozen=True)
class ImportOptions:
    """How a capture becomes a scene.

    downscale: divide image width and height by it (whole number >= 1); max_images: keep at
    most that many evenly spaced images (None: all of them, `VIDEO_FRAMES` frames of a video);
    camera_model: the COLMAP camera model of SfM (images and videos); force: replace a scene
    of that name (else an existing one is refused). kind: the capture kind recorded in
    scene.json (procedural, forward or inward: factory.nerf.space_model), None to read it off
    the poses.
    """
    downscale: int = 1
    max_images: int | None = None
    camera_model: str = capture.SfmConfig.camera_model
    force: bool = False
    kind: str | None = None


@dataclass(frozen=True)
class AddedScene:
    """What `add_scene` made: the scene (at root), the kind of its source (`detect_kind`) and
    the warnings of posing it (images skipped or left unregistered), for the caller to show."""
    scene: Scene
    root: Path
    kind: str
    warnings: tuple[str, ...]


def detect_kind(source: Path) -> str:
    """Which kind of capture source is: images, video, transforms, llff, cameras or colmap."""
    if not source.exists():
        raise FactoryError(f"{source}: no such file or folder")
    if source.is_file():
        if source.name == "cameras.json":
            return "cameras"
        if source.suffix.lower() == ".json":
            return "transforms"
        if source.suffix.lower() in VIDEO_SUFFIXES:
            return "video"
        raise FactoryError(f"{source}: not a video ({', '.join(VIDEO_SUFFIXES)}), transforms.json or cameras.json; "
                           f"give a folder of images instead")
    if (source / "poses_bounds.npy").is_file():
        return "llff"
    if (source / "transforms.json").is_file():
        return "transforms"
    if (source / "cameras.json").is_file():
        return "cameras"
    if importers.find_model(source) is not None:
        return "colmap"
    return "images"


def check_name(name: str) -> str:
    """A scene name is a plain folder name."""
    if not name or "/" in name or name.startswith("."):
        raise FactoryError(f"--name {name!r}: use a plain folder name (no '/', not starting with '.')")
    return name


def _photo_folder(source: Path) -> Path:
    """source, or its images/ subfolder when source holds no photos but that folder does."""
    has_photos = any(p.suffix.lower() in IMAGE_SUFFIXES for p in source.iterdir())
    return source / "images" if not has_photos and (source / "images").is_dir() else source


def _build(kind: str, source: Path, root: Path, name: str, options: ImportOptions,
           config: capture.SfmConfig) -> tuple[Scene, list[str]]:
    """Build the scene of source in root (work files under root/.work) -> (Scene, warnings)."""
    work = root / ".work"
    if kind == "images":
        return capture.pose_image_folder(_photo_folder(source), root, name, work, options.downscale,
                                         options.max_images, config)
    if kind == "video":
        return capture.pose_video(source, root, name, work, options.downscale,
                                  options.max_images or VIDEO_FRAMES, config)
    if kind == "transforms":
        path = source if source.is_file() else source / "transforms.json"
        return importers.import_transforms(path, root, name, options.downscale, options.max_images), []
    if kind == "llff":
        return importers.import_llff(source, root, name, options.downscale, options.max_images), []
    if kind == "cameras":
        path = source if source.is_file() else source / "cameras.json"
        return importers.import_cameras(path, root, name, options.downscale, options.max_images), []
    return importers.import_colmap(source, root, name, work, options.downscale), []


def _move_into_place(tmp: Path, target: Path) -> None:
    """Replace target by tmp; the old scene is deleted only once the new one is in place."""
    old = None
    if target.exists():
        old = target.with_name(f".old-{target.name}-{tmp.name}")
        target.rename(old)
    tmp.rename(target)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def add_scene(source: str | Path, scenes_dir: str | Path, name: str,
              options: ImportOptions = ImportOptions()) -> AddedScene:
    """Pose or import the capture at source as scene ``scenes_dir/name`` -> AddedScene.

    Checks every option and that the scene does not exist (unless options.force) before any
    work; FactoryError with one line for a bad option, a source that is not a capture or a
    capture that cannot be posed, leaving scenes_dir as it was."""
    check_downscale(options.downscale)
    check_max_images(options.max_images)
    check_name(name)
    if options.kind is not None:
        check_kind(options.kind)
    config = capture.SfmConfig(camera_model=capture.check_camera_model(options.camera_model))
    scenes_dir = Path(scenes_dir)
    target = scenes_dir / name
    if target.exists() and not options.force:
        raise FactoryError(f"{target}: scene {name!r} exists; pass --force to replace it or choose another --name")
    source = Path(source).expanduser()
    kind = detect_kind(source)
    scenes_dir.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".tmp-{name}-", dir=scenes_dir))
    tmp.chmod(0o755)                                   # mkdtemp makes it private
    try:
        _, warnings = _build(kind, source.resolve(), tmp, name, options, config)
        built = Scene.load(tmp)           # the capture kind, which picks the NeRF's space model
        built.capture = ({"kind": options.kind, "given": True} if options.kind is not None
                         else kind_from_poses(built.poses))
        built.save()
        shutil.rmtree(tmp / ".work", ignore_errors=True)
        _move_into_place(tmp, target)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    scene = Scene.load(target)
    return AddedScene(scene=scene, root=target, kind=kind,
                      warnings=(*warnings, *few_images_warning(scene, options.kind)))
