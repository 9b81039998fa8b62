"""A posed scene on disk: ``WORKSPACE/scenes/N/{images/, scene.json}``.

scene.json (version 1), which every stage reads::

    {"version": 1, "name": str,
     "frames": [{"file": "images/<file>", "source_name": str, "width": int, "height": int,
                 "K": 3x3, "cam_from_world": 3x4}],
     "near": float, "far": float,
     "to_source": {"scale": float, "rotation": 3x3, "translation": [3]},
     "sfm": {"registered": int, "total": int, "reprojection_error_px": float,
             "posed_sizes": [{"width", "height", "images"}]} | null}

Conventions: OpenCV/COLMAP cameras (x right, y down, z forward), ``x_cam = R x_world + t``,
pixel centres at ``u + 0.5``; K in pixels of the stored image. World coordinates are
*normalized scene units*: the scene is centred on what the cameras look at and scaled so the
cameras and the scene content fit in the unit sphere. ``to_source`` maps a normalized point
back to the source frame: ``x_source = scale * rotation @ x + translation``. ``near``/``far``
are z-depth bounds in normalized units. ``sfm.posed_sizes`` counts the registered images by the
size their COLMAP camera has (before undistortion, which crops each camera's images to its own
size; absent in scenes added before it was recorded).
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from factory.errors import FactoryError

SCENE_VERSION = 1


@dataclass
class Frame:
    file: str                    # relative to the scene folder, "images/<file>"
    source_name: str             # the original file name in the capture
    width: int
    height: int
    K: np.ndarray                # [3,3] pixels
    cam_from_world: np.ndarray   # [3,4] OpenCV, normalized scene units

    @property
    def camera_center(self) -> np.ndarray:
        R, t = self.cam_from_world[:, :3], self.cam_from_world[:, 3]
        return -R.T @ t


@dataclass
class Scene:
    name: str
    root: Path
    frames: list[Frame]
    near: float
    far: float
    to_source: dict = field(default_factory=lambda: {"scale": 1.0, "rotation": np.eye(3).tolist(),
                                                     "translation": [0.0, 0.0, 0.0]})
    sfm: dict | None = None
    capture: dict | None = None      # {"kind", ...}: factory.nerf.space_model's capture kind

    # -- I/O ------------------------------------------------------------------------------
    @classmethod
    def load(cls, root: str | Path) -> "Scene":
        root = Path(root)
        path = root / "scene.json"
        if not path.is_file():
            raise FactoryError(f"{root}: not a scene (no scene.json); create it with `nsf scene add` or `nsf synth`")
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise FactoryError(f"{path}: corrupt scene.json ({e.msg} at line {e.lineno})") from None
        if data.get("version") != SCENE_VERSION:
            raise FactoryError(f"{path}: scene.json version {data.get('version')!r}, expected {SCENE_VERSION}")
        frames = [Frame(file=f["file"], source_name=f.get("source_name", Path(f["file"]).name),
                        width=int(f["width"]), height=int(f["height"]),
                        K=np.asarray(f["K"], dtype=np.float64).reshape(3, 3),
                        cam_from_world=np.asarray(f["cam_from_world"], dtype=np.float64).reshape(3, 4))
                  for f in data["frames"]]
        return cls(name=data["name"], root=root, frames=frames, near=float(data["near"]),
                   far=float(data["far"]), to_source=data.get("to_source") or {}, sfm=data.get("sfm"),
                   capture=data.get("capture"))

    def to_json(self) -> dict:
        return {
            "version": SCENE_VERSION,
            "name": self.name,
            "frames": [{"file": f.file, "source_name": f.source_name, "width": int(f.width),
                        "height": int(f.height), "K": np.asarray(f.K).tolist(),
                        "cam_from_world": np.asarray(f.cam_from_world).tolist()} for f in self.frames],
            "near": float(self.near),
            "far": float(self.far),
            "to_source": _plain(self.to_source),
            "sfm": _plain(self.sfm),
            **({"capture": _plain(self.capture)} if self.capture else {}),
        }

    def save(self) -> Path:
        """Write scene.json atomically (a crash never leaves a half-written file)."""
        self.root.mkdir(parents=True, exist_ok=True)
        path = self.root / "scene.json"
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(self.to_json(), indent=1))
        os.replace(tmp, path)
        return path

    # -- helpers --------------------------------------------------------------------------
    def image_path(self, i: int) -> Path:
        return self.root / self.frames[i].file

    def load_image(self, i: int) -> np.ndarray:
        """Frame i as uint8 [H,W,3] RGB."""
        import cv2
        path = self.image_path(i)
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            raise FactoryError(f"{path}: cannot read image (missing or corrupt)")
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)

    @property
    def poses(self) -> np.ndarray:
        """[N,3,4] cam_from_world of all frames."""
        return np.stack([f.cam_from_world for f in self.frames])

    @property
    def sizes(self) -> list[tuple[tuple[int, int], int]]:
        """size_counts of the frames: one entry when every image has the same size. Frames of
        different sizes each keep their own size and K through fitting and rendering."""
        return size_counts([(f.height, f.width) for f in self.frames])

    @property
    def intrinsics(self) -> np.ndarray:
        """[N,3,3] K of all frames."""
        return np.stack([f.K for f in self.frames])


def size_counts(sizes: list[tuple[int, int]]) -> list[tuple[tuple[int, int], int]]:
    """Image sizes (height, width) -> [((height, width), how many)], most common first, then the
    larger."""
    counts: dict[tuple[int, int], int] = {}
    for size in sizes:
        counts[tuple(size)] = counts.get(tuple(size), 0) + 1
    return sorted(counts.items(), key=lambda item: (-item[1], -item[0][0] * item[0][1], item[0]))


def _plain(obj):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def camera_centers(cam_from_world: np.ndarray) -> np.ndarray:
    """[N,3,4] -> [N,3] camera centres in world coordinates."""
    R, t = cam_from_world[:, :, :3], cam_from_world[:, :, 3]
    return -np.einsum("nji,nj->ni", R, t)


def look_at_point(cam_from_world: np.ndarray) -> np.ndarray | None:
    """Least-squares point closest to all optical axes; None when the axes are near-parallel."""
    C = camera_centers(cam_from_world)
    dirs = cam_from_world[:, 2, :3]                 # [N,3] camera z axis in world coords
    A = np.zeros((3, 3))
    b = np.zeros(3)
    for c, d in zip(C, dirs):
        P = np.eye(3) - np.outer(d, d)
        A += P
        b += P @ c
    if np.linalg.cond(A) > 1e6:
        return None
    return np.linalg.solve(A, b)


def visible_depths(cam_from_world: np.ndarray, K: np.ndarray, hw: np.ndarray, points: np.ndarray) -> np.ndarray:
    """cam_from_world [N,3,4], K [N,3,3], hw [N,2] (height, width), points [P,3] -> [M] z-depths
    of the (view, point) pairs whose point projects inside the view's image, in front of it.
    One view at a time, so memory stays O(P) for large captures."""
    depths = []
    for pose, k, (h, w) in zip(cam_from_world, K, hw):
        cam = points @ pose[:, :3].T + pose[:, 3]                      # [P,3] camera coordinates
        z = cam[:, 2]
        front = z > 0
        uv = cam[front] @ np.asarray(k, dtype=np.float64).T            # [F,3]
        u, v = uv[:, 0] / uv[:, 2], uv[:, 1] / uv[:, 2]
        depths.append(z[front][(u >= 0) & (u <= w) & (v >= 0) & (v <= h)])
    return np.concatenate(depths)


def normalize(cam_from_world: np.ndarray, K: np.ndarray, hw: np.ndarray, points: np.ndarray | None = None,
              depth_range: tuple[float, float] | None = None):
    """Centre and scale source poses into normalized scene units.

    cam_from_world: [N,3,4] in source units; K: [N,3,3] pixels; hw: [N,2] (height, width) of
    each view. points: optional [P,3] sparse scene points (source units). depth_range:
    optional (near, far) z-depths in source units (e.g. LLFF bounds).
    The centre is the median of the robust (2-98 percentile) points, else the look-at point of
    the optical axes, else the mean camera centre. The scale makes the cameras and the robust
    points fit in the unit sphere. near/far come from the points' z-depths in the views that
    see them (inside the image): a point seen by no view, or one beside a camera that looks
    away from it, bounds nothing. Returns (cam_from_world_normalized [N,3,4], to_source dict,
    near, far) with near/far as z-depth bounds in normalized units.
    """
    cfw = np.asarray(cam_from_world, dtype=np.float64)
    C = camera_centers(cfw)
    pts = None
    if points is not None and len(points) >= 8:
        pts = np.asarray(points, dtype=np.float64)
        lo, hi = np.percentile(pts, 2, axis=0), np.percentile(pts, 98, axis=0)
        pts = pts[np.all((pts >= lo) & (pts <= hi), axis=1)]
    if pts is None and depth_range is not None:
        # Pseudo-points along each optical axis at the near and far depth.
        dirs = cfw[:, 2, :3]
        pts = np.concatenate([C + depth_range[0] * dirs, C + depth_range[1] * dirs])
    if pts is not None and len(pts):
        center = np.median(pts, axis=0)
    else:
        center = look_at_point(cfw)
        if center is None:
            center = C.mean(axis=0)
    extent = np.linalg.norm(C - center, axis=1).max()
    if pts is not None and len(pts):
        extent = max(extent, np.percentile(np.linalg.norm(pts - center, axis=1), 98))
    scale = float(extent) if extent > 0 else 1.0
    R = cfw[:, :, :3]
    t = cfw[:, :, 3]
    t_new = (np.einsum("nij,j->ni", R, center) + t) / scale       # [N,3]
    out = np.concatenate([R, t_new[:, :, None]], axis=2)           # [N,3,4]
    if pts is not None and len(pts):
        pn = (pts - center) / scale
        z = visible_depths(out, K, hw, pn)
        near = float(np.percentile(z, 1)) * 0.8 if z.size else 0.05
        far = float(np.percentile(z, 99)) * 1.2 if z.size else 2.5
    else:
        near, far = 0.05, 2.5
    if depth_range is not None and (points is None or len(points) < 8):
        near, far = depth_range[0] / scale * 0.9, depth_range[1] / scale * 1.1
    near = max(near, 1e-3)
    to_source = {"scale": scale, "rotation": np.eye(3).tolist(), "translation": center.tolist()}
    return out, to_source, near, far
