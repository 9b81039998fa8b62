"""Posed captures -> Scene: COLMAP models (also SfM's output), transforms.json, LLFF folders and
cameras.json folders of known cameras.

Every importer writes ``root/images/`` (PINHOLE: distortion removed) and ``root/scene.json``
with OpenCV ``cam_from_world`` in normalized scene units (see factory.scene). Source axis
conventions are converted here and nowhere else:

- transforms.json (instant-ngp / nerfstudio): ``transform_matrix`` is camera-to-world with
  OpenGL camera axes (x right, y up, looking along -z): negate its 2nd and 3rd rotation columns.
- LLFF ``poses_bounds.npy`` [N,17]: ``[R | t | hwf]`` (3x5, row-major) + (near, far); R's
  columns are the camera's down, right, back axes, so OpenCV camera-to-world is
  ``[R[:,1], R[:,0], -R[:,2]]``; hwf is for the full-resolution photos.
- cameras.json (known cameras, e.g. the Strecha benchmark's ground truth): per image ``K``,
  ``R_cam_to_world`` (its columns are the camera's x right, y down, z forward axes in the
  world) and the centre ``C``, in pixels of the stored image with the origin at its top-left
  corner; ``x_cam = R^T (X - C)``, so ``cam_from_world = [R^T | -R^T C]``.
"""
from __future__ import annotations

import json
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pycolmap

from factory.errors import FactoryError
from factory.scenes.images import IMAGE_SUFFIXES, downscale_image, evenly_spaced, read_image, store_image
from factory.scene import Frame, Scene, normalize, size_counts
from factory.scenes.triangulate import triangulate_views

PINHOLE_MODELS = ("PINHOLE", "SIMPLE_PINHOLE")
MODEL_FILES = ("cameras", "images")


@dataclass
class PosedImage:
    """One source view: the image file and its camera in source units (OpenCV axes)."""
    path: Path
    K: np.ndarray                 # [3,3] pixels of the image at `path`
    cam_from_world: np.ndarray    # [3,4]
    distortion: np.ndarray | None = None   # OpenCV (k1, k2, p1, p2[, k3]) or None


def assemble_scene(root: Path, name: str, views: list[PosedImage], downscale: int = 1,
                   points: np.ndarray | None = None, depth_range: tuple[float, float] | None = None,
                   sfm: dict | None = None, triangulate: bool = False) -> Scene:
    """Write the views' images (undistorted, downscaled) into root/images and save scene.json.
    triangulate: the source has cameras but no points; sparse points are triangulated from the
    stored images (factory.scenes.triangulate), so that near/far and the scene's centre and scale come
    from its content as for an SfM model."""
    if len(views) < 3:
        raise FactoryError(f"{name}: only {len(views)} posed image(s); at least 3 are needed")
    files = [v.path.name if v.path.suffix.lower() in IMAGE_SUFFIXES else v.path.stem + ".png" for v in views]
    if len(set(files)) != len(files):
        raise FactoryError(f"{name}: two source images share the file name; rename them so names are unique")
    images = root / "images"
    images.mkdir(parents=True, exist_ok=True)
    frames, grays = [], []
    for v, file in zip(views, files):
        rgb = read_image(v.path)
        if rgb is None:
            raise FactoryError(f"{v.path}: cannot read image (missing or corrupt); fix or remove it from the source")
        K = np.array(v.K, dtype=np.float64)
        if v.distortion is not None and np.any(v.distortion != 0):
            K_cv = K.copy()
            K_cv[:2, 2] -= 0.5                                  # OpenCV: pixel centres at integers
            rgb = cv2.undistort(rgb, K_cv, v.distortion)        # same K, now PINHOLE
        h0, w0 = rgb.shape[:2]
        rgb = downscale_image(rgb, downscale)
        h, w = rgb.shape[:2]
        K[0] *= w / w0                                          # pixel edges scale exactly
        K[1] *= h / h0
        store_image(rgb, images / file, v.path)
        if triangulate:
            grays.append(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY))
        frames.append(Frame(file=f"images/{file}", source_name=v.path.name, width=w, height=h,
                            K=K, cam_from_world=np.asarray(v.cam_from_world, dtype=np.float64)))
    K, cfw = np.stack([f.K for f in frames]), np.stack([f.cam_from_world for f in frames])
    if triangulate:
        points = triangulate_views(grays, K, cfw)[0]
    cfw, to_source, near, far = normalize(cfw, K, np.array([(f.height, f.width) for f in frames]), points, depth_range)
    for f, pose in zip(frames, cfw):
        f.cam_from_world = pose
    scene = Scene(name=name, root=root, frames=frames, near=near, far=far, to_source=to_source, sfm=sfm)
    scene.save()
    return scene


# -- COLMAP models ----------------------------------------------------------------------------
@contextmanager
def colmap_logging(verbose: bool = False):
    """COLMAP's log lines on stderr: all of them when verbose, else none (failures become FactoryErrors)."""
    level = pycolmap.logging.minloglevel
    pycolmap.logging.minloglevel = 0 if verbose else 3
    try:
        yield
    finally:
        pycolmap.logging.minloglevel = level


def find_model(folder: Path) -> Path | None:
    """The folder holding cameras/images .bin or .txt: folder itself, folder/sparse[/0] or folder/0."""
    for cand in (folder, folder / "sparse" / "0", folder / "sparse", folder / "0"):
        if all((cand / f"{m}.bin").is_file() or (cand / f"{m}.txt").is_file() for m in MODEL_FILES):
            return cand
    return None


def find_model_images(model_dir: Path) -> Path | None:
    """The images folder of a COLMAP project: next to the model or up to two levels above."""
    for up in (model_dir, model_dir.parent, model_dir.parent.parent):
        if (up / "images").is_dir():
            return up / "images"
    return None


def sfm_summary(rec: pycolmap.Reconstruction, total: int) -> dict:
    """scene.json's ``sfm`` record of a COLMAP model (factory.scene): registered of total images,
    the mean reprojection error and the registered images' sizes as posed."""
    posed = size_counts([(im.camera.height, im.camera.width) for im in rec.images.values() if im.has_pose])
    return {"registered": int(rec.num_reg_images()), "total": int(total),
            "reprojection_error_px": float(rec.compute_mean_reprojection_error()),
            "posed_sizes": [{"width": int(w), "height": int(h), "images": n} for (h, w), n in posed]}


def undistort_model(rec: pycolmap.Reconstruction, image_dir: Path, work_dir: Path) -> tuple[pycolmap.Reconstruction, Path]:
    """PINHOLE copy of rec and its undistorted images (pycolmap's undistorter), in work_dir."""
    if all(c.model_name in PINHOLE_MODELS for c in rec.cameras.values()):
        return rec, image_dir
    model_in = work_dir / "distorted"
    model_in.mkdir(parents=True, exist_ok=True)
    rec.write(model_in)
    out = work_dir / "undistorted"
    with colmap_logging():
        pycolmap.undistort_images(out, model_in, image_dir, jpeg_quality=95)
    return pycolmap.Reconstruction(out / "sparse"), out / "images"


def scene_from_reconstruction(rec: pycolmap.Reconstruction, image_dir: Path, root: Path, name: str,
                              work_dir: Path, total: int | None = None, downscale: int = 1) -> Scene:
    """Scene of the registered images of a COLMAP model (source units) whose images are in image_dir."""
    sfm = sfm_summary(rec, rec.num_images() if total is None else total)
    rec, image_dir = undistort_model(rec, image_dir, work_dir)
    views = []
    for image in sorted((im for im in rec.images.values() if im.has_pose), key=lambda im: im.name):
        path = image_dir / image.name
        if not path.is_file():
            raise FactoryError(f"{path}: image of the COLMAP model is missing; put the model's images there")
        views.append(PosedImage(path=path, K=image.camera.calibration_matrix(),
                                cam_from_world=image.cam_from_world().matrix()))
    points = np.array([p.xyz for p in rec.points3D.values()]).reshape(-1, 3)
    return assemble_scene(root, name, views, downscale=downscale, points=points, sfm=sfm)


def import_colmap(source: Path, root: Path, name: str, work_dir: Path, downscale: int = 1) -> Scene:
    model_dir = find_model(source)
    if model_dir is None:
        raise FactoryError(f"{source}: no COLMAP model (cameras and images .bin/.txt) found")
    image_dir = find_model_images(model_dir)
    if image_dir is None:
        raise FactoryError(f"{model_dir}: COLMAP model without an images/ folder next to it or above it")
    try:
        rec = pycolmap.Reconstruction(model_dir)
    except Exception as e:  # pycolmap raises plain RuntimeError/ValueError on bad files
        raise FactoryError(f"{model_dir}: cannot read the COLMAP model ({str(e).splitlines()[0]})") from None
    return scene_from_reconstruction(rec, image_dir, root, name, work_dir, downscale=downscale)


# -- transforms.json ----------------------------------------------------------------------------
def _resolve_frame_file(base: Path, file_path: str) -> Path:
    path = (base / file_path).resolve()
    if path.suffix == "" and not path.exists():               # NeRF-synthetic style "./train/r_0"
        for suffix in IMAGE_SUFFIXES:
            if path.with_suffix(suffix).exists():
                return path.with_suffix(suffix)
    return path


def _intrinsics(meta: dict, frame: dict, path: Path) -> tuple[np.ndarray, np.ndarray]:
    """K [3,3] and OpenCV distortion (k1,k2,p1,p2,k3) from frame keys, falling back to the file's."""
    get = lambda k, default=None: frame.get(k, meta.get(k, default))  # noqa: E731
    w, h = get("w"), get("h")
    if w is None or h is None:
        img = read_image(path)
        if img is None:
            raise FactoryError(f"{path}: cannot read image (missing or corrupt)")
        h, w = img.shape[:2]
    fx, fy = get("fl_x"), get("fl_y")
    if fx is None and get("camera_angle_x") is not None:
        fx = 0.5 * float(w) / np.tan(0.5 * float(get("camera_angle_x")))
    if fy is None and get("camera_angle_y") is not None:
        fy = 0.5 * float(h) / np.tan(0.5 * float(get("camera_angle_y")))
    if fx is None and fy is None:
        raise FactoryError(f"{path}: transforms.json has no focal length (fl_x or camera_angle_x)")
    fx = fy if fx is None else fx
    fy = fx if fy is None else fy
    K = np.array([[fx, 0.0, get("cx", w / 2)], [0.0, fy, get("cy", h / 2)], [0.0, 0.0, 1.0]], dtype=np.float64)
    dist = np.array([get(k, 0.0) for k in ("k1", "k2", "p1", "p2", "k3")], dtype=np.float64)
    return K, dist


def import_transforms(json_path: Path, root: Path, name: str, downscale: int = 1,
                      max_images: int | None = None) -> Scene:
    try:
        meta = json.loads(json_path.read_text())
    except json.JSONDecodeError as e:
        raise FactoryError(f"{json_path}: not valid JSON ({e.msg} at line {e.lineno})") from None
    frames = meta.get("frames") if isinstance(meta, dict) else None
    if not frames:
        raise FactoryError(f"{json_path}: no \"frames\" list; not an instant-ngp/nerfstudio transforms.json")
    model = meta.get("camera_model", "OPENCV")
    if model not in ("OPENCV", "PINHOLE", "SIMPLE_PINHOLE"):
        raise FactoryError(f"{json_path}: camera_model {model} is not supported (only OPENCV/PINHOLE); "
                           f"add the images as a plain folder to pose them by SfM instead")
    frames = sorted(frames, key=lambda f: f.get("file_path", ""))
    base = json_path.parent
    paths = [_resolve_frame_file(base, f["file_path"]) for f in frames]
    missing = [f["file_path"] for f, p in zip(frames, paths) if not p.is_file()]
    if missing:
        raise FactoryError(f"{json_path}: {len(missing)} of {len(frames)} frame images missing "
                           f"(first: {missing[0]} under {base}); copy them next to transforms.json")
    views = []
    for i in evenly_spaced(len(frames), max_images):
        c2w = np.asarray(frames[i]["transform_matrix"], dtype=np.float64)[:3, :4].copy()
        c2w[:, 1:3] *= -1.0                                    # OpenGL -> OpenCV camera axes
        R = c2w[:, :3].T
        K, dist = _intrinsics(meta, frames[i], paths[i])
        views.append(PosedImage(path=paths[i], K=K, cam_from_world=np.concatenate([R, -R @ c2w[:, 3:]], axis=1),
                                distortion=dist if np.any(dist != 0) else None))
    return assemble_scene(root, name, views, downscale=downscale, triangulate=True)


# -- LLFF ---------------------------------------------------------------------------------------
def _llff_images(folder: Path, n: int) -> list[Path]:
    """The sorted images of the first of images/, images_2/, images_4/, ... holding n images."""
    candidates = sorted((p for p in folder.iterdir() if p.is_dir() and p.name.startswith("images")),
                        key=lambda p: (p.name != "images", len(p.name), p.name))
    for d in candidates:
        files = sorted(p for p in d.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if len(files) == n:
            return files
    found = ", ".join(f"{d.name} ({sum(p.suffix.lower() in IMAGE_SUFFIXES for p in d.iterdir())})" for d in candidates)
    raise FactoryError(f"{folder}: poses_bounds.npy has {n} poses but no images folder holds {n} images "
                       f"(found: {found or 'none'})")


def import_llff(folder: Path, root: Path, name: str, downscale: int = 1, max_images: int | None = None) -> Scene:
    try:
        data = np.load(folder / "poses_bounds.npy")
    except (OSError, ValueError) as e:
        raise FactoryError(f"{folder / 'poses_bounds.npy'}: cannot read ({e})") from None
    if data.ndim != 2 or data.shape[1] != 17:
        raise FactoryError(f"{folder / 'poses_bounds.npy'}: shape {data.shape}, expected (N, 17)")
    files = _llff_images(folder, len(data))
    views = []
    for i in evenly_spaced(len(data), max_images):
        m = data[i, :15].reshape(3, 5)
        R_llff, centre, (h_full, w_full, focal) = m[:, :3], m[:, 3], m[:, 4]
        c2w_R = np.stack([R_llff[:, 1], R_llff[:, 0], -R_llff[:, 2]], axis=1)   # [right, down, forward]
        img = read_image(files[i])
        if img is None:
            raise FactoryError(f"{files[i]}: cannot read image (missing or corrupt)")
        h, w = img.shape[:2]
        f = focal * w / w_full
        K = np.array([[f, 0.0, w / 2], [0.0, focal * h / h_full, h / 2], [0.0, 0.0, 1.0]])
        R = c2w_R.T
        views.append(PosedImage(path=files[i], K=K, cam_from_world=np.concatenate([R, -(R @ centre)[:, None]], axis=1)))
    bounds = data[:, 15:17]
    return assemble_scene(root, name, views, downscale=downscale,
                          depth_range=(float(bounds[:, 0].min()), float(bounds[:, 1].max())))


# -- cameras.json -------------------------------------------------------------------------------
CAMERA_KEYS = ("image", "K", "R_cam_to_world", "C", "width", "height")


def _known_camera(json_path: Path, i: int, cam) -> tuple[Path, np.ndarray, np.ndarray, tuple[int, int]]:
    """cameras[i] of cameras.json -> (image path, K [3,3], cam_from_world [3,4], (width, height))."""
    where = f"{json_path}: cameras[{i}]"
    missing = [k for k in CAMERA_KEYS if k not in cam] if isinstance(cam, dict) else list(CAMERA_KEYS)
    if missing:
        raise FactoryError(f"{where} lacks {', '.join(missing)}; each camera needs {', '.join(CAMERA_KEYS)}")
    try:
        K = np.asarray(cam["K"], dtype=np.float64)
        R = np.asarray(cam["R_cam_to_world"], dtype=np.float64)
        C = np.asarray(cam["C"], dtype=np.float64)
        size = (int(cam["width"]), int(cam["height"]))
    except (TypeError, ValueError):
        raise FactoryError(f"{where}: K, R_cam_to_world, C, width and height must be numbers") from None
    if K.shape != (3, 3) or R.shape != (3, 3) or C.shape != (3,):
        raise FactoryError(f"{where}: K {K.shape}, R_cam_to_world {R.shape}, C {C.shape}; expected 3x3, 3x3, 3")
    if not (np.isfinite(K).all() and np.isfinite(R).all() and np.isfinite(C).all()):
        raise FactoryError(f"{where}: K, R_cam_to_world or C holds a non-finite number")
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-3) or np.linalg.det(R) < 0:
        raise FactoryError(f"{where}: R_cam_to_world is not a rotation (R^T R != I or det < 0)")
    return json_path.parent / str(cam["image"]), K, np.concatenate([R.T, -(R.T @ C)[:, None]], axis=1), size


def import_cameras(json_path: Path, root: Path, name: str, downscale: int = 1,
                   max_images: int | None = None) -> Scene:
    """Scene of a cameras.json of known cameras (module docstring); its sparse points, which
    centre and scale the scene and set near/far, are triangulated from the images."""
    try:
        meta = json.loads(json_path.read_text())
    except json.JSONDecodeError as e:
        raise FactoryError(f"{json_path}: not valid JSON ({e.msg} at line {e.lineno})") from None
    cameras = meta.get("cameras") if isinstance(meta, dict) else None
    if not isinstance(cameras, list) or not cameras:
        raise FactoryError(f"{json_path}: no \"cameras\" list of {{{', '.join(CAMERA_KEYS)}}} per image")
    known = sorted((_known_camera(json_path, i, c) for i, c in enumerate(cameras)), key=lambda k: k[0].name)
    missing = [k[0] for k in known if not k[0].is_file()]
    if missing:
        raise FactoryError(f"{json_path}: {len(missing)} of {len(known)} images missing (first: {missing[0]}); "
                           f"\"image\" is relative to the folder of cameras.json")
    views = []
    for i in evenly_spaced(len(known), max_images):
        path, K, cam_from_world, (w, h) = known[i]
        rgb = read_image(path)
        if rgb is None:
            raise FactoryError(f"{path}: cannot read image of {json_path.name} (missing or corrupt)")
        if rgb.shape[:2] != (h, w):
            raise FactoryError(f"{json_path}: {path.name} is {rgb.shape[1]}x{rgb.shape[0]} but its camera says "
                               f"{w}x{h}; K must be in pixels of the stored image")
        views.append(PosedImage(path=path, K=K, cam_from_world=cam_from_world))
    return assemble_scene(root, name, views, downscale=downscale, triangulate=True)
