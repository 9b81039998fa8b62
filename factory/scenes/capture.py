"""Structure from motion with pycolmap on CPU: photos or a video -> a COLMAP model -> a Scene.

SIFT features, exhaustive matching (sequential matching above ``sequential_above`` images),
incremental mapping with the principal point refined in bundle adjustment, largest model kept.
Each stage is announced as it begins and ends with its counts (features, matched and verified
pairs, registered images), and the mapping shows the images registered as they are: a large
capture's SfM takes minutes (common.progress: a bar on a terminal, plain lines in a log).
The whole capture shares one camera when all images have the same size. The result is a
COLMAP model in the capture's (arbitrary) units; `factory.scenes.importers.scene_from_reconstruction`
turns it into a normalized Scene (undistorting to PINHOLE when needed). Only registered images
enter the scene; fewer than 3 registered is an error.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import pycolmap

from common.progress import Progress
from factory.errors import FactoryError
from factory.scenes.images import MIN_IMAGES, copy_images, scan_folder
from factory.scenes.importers import colmap_logging, scene_from_reconstruction
from factory.scene import Scene
from factory.scenes.video import extract_frames


@dataclass
class SfmConfig:
    camera_model: str = "SIMPLE_RADIAL"   # any pycolmap camera model name (OPENCV, PINHOLE, ...)
    max_features: int = 8192              # SIFT features per image
    sequential_above: int = 150           # sequential instead of exhaustive matching above this count
    sequential_overlap: int = 10          # neighbours matched per image in sequential mode
    refine_principal_point: bool = True   # fountain-P11 median rotation error: fixed 0.48 deg, refined 0.20
    num_threads: int = -1                 # -1: all cores
    seed: int = 0
    verbose: bool = False                 # show COLMAP's own log lines


def check_camera_model(name: str) -> str:
    models = [m for m in pycolmap.CameraModelId.__members__ if m != "INVALID"]
    if name.upper() not in models:
        raise FactoryError(f"--camera-model {name}: unknown; choose one of {', '.join(models)}")
    return name.upper()


def _same_size(image_dir: Path, names: list[str]) -> bool:
    """Whether every image has the same exact size (then SfM fits one camera for all; else one
    per image). Exact, not from reduced decodes: 768x512 and 765x510 reduce alike."""
    sizes = set()
    for n in names:
        img = cv2.imread(str(image_dir / n), cv2.IMREAD_GRAYSCALE)
        sizes.add(None if img is None else img.shape)
    return len(sizes) == 1


def _extract(image_dir: Path, names: list[str], db: Path, model: str, config: SfmConfig) -> None:
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = model
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = config.num_threads
    extraction.sift.max_num_features = config.max_features
    mode = pycolmap.CameraMode.SINGLE if _same_size(image_dir, names) else pycolmap.CameraMode.PER_IMAGE
    pycolmap.extract_features(db, image_dir, image_names=names, camera_mode=mode, reader_options=reader,
                              extraction_options=extraction, device=pycolmap.Device.cpu)


def _stage(title: str, total: int | None, unit: str) -> Progress:
    """The progress of one SfM stage, announced as it begins."""
    shown = Progress(f"SfM: {title}", total, unit)
    shown.note(f"SfM: {title}" + (f" ({total} {unit}s)" if total else "") + " ...")
    return shown


def _database_counts(db: Path) -> dict[str, int]:
    """What the stages wrote to the COLMAP database: keypoints, matched and verified image pairs."""
    with pycolmap.Database.open(db) as d:
        return {"keypoints": d.num_keypoints(), "matched": d.num_matched_image_pairs(),
                "verified": d.num_verified_image_pairs()}


def _match(db: Path, count: int, config: SfmConfig) -> None:
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = config.num_threads
    if count > config.sequential_above:
        pairing = pycolmap.SequentialPairingOptions()
        pairing.overlap = config.sequential_overlap
        pycolmap.match_sequential(db, matching_options=matching, pairing_options=pairing, device=pycolmap.Device.cpu)
    else:
        pycolmap.match_exhaustive(db, matching_options=matching, device=pycolmap.Device.cpu)


def _map(db: Path, image_dir: Path, sparse: Path, config: SfmConfig, shown: Progress) -> dict:
    """Incremental mapping; `shown` counts the images of the model being built as they register
    (COLMAP calls back after the initial pair and after each next image; a new model after a
    failed one starts again from its own pair)."""
    models = {"started": 0, "registered": 0}

    def initial_pair() -> None:
        models["started"] += 1
        models["registered"] = 2
        shown.update(at=2, **({"model": models["started"]} if models["started"] > 1 else {}))

    def next_image() -> None:
        models["registered"] += 1
        shown.update(at=models["registered"])

    options = pycolmap.IncrementalPipelineOptions()
    options.ba_refine_principal_point = config.refine_principal_point
    options.min_model_size = MIN_IMAGES       # default 10 would drop small captures' models
    options.num_threads = config.num_threads
    options.random_seed = config.seed
    options.mapper.random_seed = config.seed
    options.triangulation.random_seed = config.seed
    sparse.mkdir(parents=True, exist_ok=True)
    return pycolmap.incremental_mapping(db, image_dir, sparse, options=options, initial_image_pair_callback=initial_pair,
                                        next_image_callback=next_image)


def run_sfm(image_dir: Path, names: list[str], work_dir: Path, config: SfmConfig = SfmConfig(),
            source: Path | None = None) -> pycolmap.Reconstruction:
    """The largest model (capture units) posing the images `names` of image_dir; work_dir
    receives database.db and sparse/. source names the capture in errors (default image_dir)."""
    model = check_camera_model(config.camera_model)
    work_dir.mkdir(parents=True, exist_ok=True)
    db = work_dir / "database.db"
    if db.exists():
        db.unlink()
    pycolmap.set_random_seed(config.seed)
    n = len(names)
    with colmap_logging(config.verbose):
        with _stage("features", n, "image") as shown:
            _extract(image_dir, names, db, model, config)
            shown.update(n, keypoints=_database_counts(db)["keypoints"])
        with _stage("matching", None if n > config.sequential_above else n * (n - 1) // 2, "pair") as shown:
            _match(db, n, config)
            counts = _database_counts(db)
            shown.update(at=counts["matched"], verified=counts["verified"])
        with _stage("mapping", n, "image") as shown:
            models = _map(db, image_dir, work_dir / "sparse", config, shown)
            if models:
                shown.update(at=max(r.num_reg_images() for r in models.values()),
                             **({"models": len(models)} if len(models) > 1 else {}))
    if not models:
        raise FactoryError(f"{source or image_dir}: COLMAP could not register any of the {len(names)} images "
                           f"(too little texture or overlap between views?); retake the capture "
                           f"with more overlap and textured surfaces")
    return max(models.values(), key=lambda r: r.num_reg_images())


def _pose_input(source: Path, input_dir: Path, names: list[str], root: Path, name: str, work_dir: Path,
                config: SfmConfig) -> tuple[Scene, list[str]]:
    """SfM on input_dir/names, then the Scene of its registered images (PINHOLE) in root."""
    rec = run_sfm(input_dir, names, work_dir, config, source)
    registered = {im.name for im in rec.images.values() if im.has_pose}
    if len(registered) < MIN_IMAGES:
        raise FactoryError(f"{source}: COLMAP registered only {len(registered)} of {len(names)} images "
                           f"(too little texture or overlap?); at least {MIN_IMAGES} are needed")
    warnings = []
    if len(registered) < len(names):
        left_out = sorted(set(names) - registered)
        warnings.append(f"registered {len(registered)} of {len(names)} images; left out "
                        f"{', '.join(left_out[:3])}{' ...' if len(left_out) > 3 else ''}")
    scene = scene_from_reconstruction(rec, input_dir, root, name, work_dir, total=len(names))
    return scene, warnings


def pose_image_folder(folder: Path, root: Path, name: str, work_dir: Path, downscale: int = 1,
                      max_images: int | None = None, config: SfmConfig = SfmConfig()) -> tuple[Scene, list[str]]:
    """Scene (in root) from a folder of photos by SfM; returns it and the warnings (skipped files...)."""
    found = scan_folder(folder, max_images)
    input_dir = work_dir / "input"
    names = copy_images(found.paths, input_dir, downscale)
    scene, warnings = _pose_input(folder, input_dir, names, root, name, work_dir, config)
    return scene, found.warnings() + warnings


def pose_video(video: Path, root: Path, name: str, work_dir: Path, downscale: int = 1,
               max_images: int = 100, config: SfmConfig = SfmConfig()) -> tuple[Scene, list[str]]:
    """Scene (in root) from ~max_images sharp frames of a video by SfM; returns it and the warnings."""
    input_dir = work_dir / "input"
    names = extract_frames(video, input_dir, max_images, downscale)
    if len(names) < MIN_IMAGES:
        raise FactoryError(f"{video}: only {len(names)} sharp frame(s); film longer or steadier")
    return _pose_input(video, input_dir, names, root, name, work_dir, config)
