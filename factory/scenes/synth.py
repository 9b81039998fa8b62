"""Procedural scenes with exact ground truth, ray-cast analytically in numpy.

A scene is a closed room (an oriented box seen from inside: textured walls, floor and
ceiling) holding textured boxes and spheres, so every ray hits a surface and the exact AO is
1. Textures are real photos that scikit-image ships offline, plus seeded multi-scale noise.
Shading is Lambertian under a fixed light, hence view-independent: a NeRF can match it.

Layouts (camera paths imitate a handheld capture, with seeded jitter of position, aim and roll):
- ``room``: objects in the middle of the room, cameras on an arc around them (~12 degrees
  between neighbours, at most 150 degrees);
- ``objects``: the same kind of room, cameras on a full 360 degree orbit;
- ``forward``: objects in front of the back wall, cameras on a small jittered patch looking
  forward (LLFF-like).

World frame: normalized scene units, y points down (the floor is at +y), so upright OpenCV
cameras (x right, y down, z forward) have level horizons. Cameras and objects lie inside the
unit sphere; the room's walls are at distance <= 1 from the origin along each axis.

On disk, ``WORKSPACE/scenes/N/``:
- ``images/NNNN.png``: uint8 RGB, each pixel the mean of ``supersample``^2 rays spread over
  the pixel (box filter), textures prefiltered to each ray's footprint (mipmaps);
- ``depth/NNNN.npy``: float32 [H,W] exact z-depth (normalized units, OpenCV camera z) of the
  ray through the pixel centre ``K^-1 [u+0.5, v+0.5, 1]``;
- ``synth.json``: the analytic description (primitives, textures, light, supersample);
- ``scene.json``: exact poses (factory.scene.Scene), near/far from the true depths,
  identity ``to_source``, ``sfm`` null.
"""
from __future__ import annotations

import json
import shutil
from functools import lru_cache
from pathlib import Path

import numpy as np

from factory.errors import FactoryError
from factory.scene import Frame, Scene

SYNTH_VERSION = 1
LAYOUTS = ("room", "objects", "forward")
PHOTOS = ("astronaut", "coffee", "chelsea", "rocket", "immunohistochemistry",
          "brick", "grass", "gravel", "camera", "moon", "coins", "page", "text")
ROOM_HALF = (1.0, 0.55, 1.0)        # half extents of the room (x, y, z)
TEXTURE_SIZE = 512                  # texture side after resizing (texels)
_EPS = 1e-6


# -- textures -------------------------------------------------------------------------------

def noise_texture(seed: int, size: int = TEXTURE_SIZE) -> np.ndarray:
    """Seeded multi-scale colour noise, float32 [size,size,3] in [0,1]."""
    import cv2
    rng = np.random.default_rng(seed)
    out = np.zeros((size, size, 3), np.float32)
    total = 0.0
    for octave in range(2, 9):
        cells = 2 ** octave
        amp = 0.9 ** octave
        grid = rng.random((cells + 1, cells + 1, 3)).astype(np.float32)
        out += amp * cv2.resize(grid, (size, size), interpolation=cv2.INTER_CUBIC)
        total += amp
    out /= total
    lo, hi = np.percentile(out, 1, axis=(0, 1)), np.percentile(out, 99, axis=(0, 1))
    return np.clip((out - lo) / np.maximum(hi - lo, 1e-6), 0.0, 1.0)


@lru_cache(maxsize=64)
def _texture(spec: str) -> np.ndarray:
    """Texture named ``photo:<skimage name>`` or ``noise:<seed>`` -> float32 [T,T,3] in [0,1].

    Grey photos are tinted by a low-frequency colour noise field so each face has colour."""
    import cv2
    import skimage.data
    kind, _, arg = spec.partition(":")
    if kind == "noise":
        return noise_texture(int(arg))
    if kind != "photo" or arg not in PHOTOS:
        raise FactoryError(f"synth texture {spec!r}: unknown (use noise:<seed> or photo:<{'|'.join(PHOTOS)}>)")
    img = np.asarray(getattr(skimage.data, arg)())
    img = img.astype(np.float32) / (255.0 if img.dtype == np.uint8 else 1.0)
    img = cv2.resize(img, (TEXTURE_SIZE, TEXTURE_SIZE), interpolation=cv2.INTER_AREA)
    if img.ndim == 2:
        tint = noise_texture(sum(map(ord, arg)))
        img = img[:, :, None] * (0.35 + 0.65 * tint)        # [T,T,3]
    return np.ascontiguousarray(img[:, :, :3], dtype=np.float32)


@lru_cache(maxsize=64)
def _mipmaps(spec: str) -> tuple[np.ndarray, ...]:
    """Mip pyramid of a texture: level k is the texture area-averaged down 2^k times (to 4x4)."""
    import cv2
    levels = [_texture(spec)]
    while levels[-1].shape[0] > 4:
        t = levels[-1]
        levels.append(cv2.resize(t, (t.shape[1] // 2, t.shape[0] // 2), interpolation=cv2.INTER_AREA))
    return tuple(levels)


def _sample_mip(pyramid: tuple[np.ndarray, ...], u: np.ndarray, v: np.ndarray, level: np.ndarray) -> np.ndarray:
    """Trilinear lookup: bilinear in the two mip levels around the fractional `level` [N]."""
    level = np.clip(level, 0.0, len(pyramid) - 1.0)
    lo = np.minimum(level.astype(np.int64), len(pyramid) - 2)
    frac = (level - lo)[:, None]
    out = np.zeros((len(u), 3), np.float32)
    for k in np.unique(lo):
        m = lo == k
        out[m] = (_sample(pyramid[k], u[m], v[m]) * (1 - frac[m]) + _sample(pyramid[k + 1], u[m], v[m]) * frac[m])
    return out


def _mirror(x: np.ndarray) -> np.ndarray:
    """Mirrored-repeat wrap of texture coordinates into [0,1] (continuous at every integer)."""
    f = np.mod(x, 2.0)
    return np.where(f > 1.0, 2.0 - f, f)


def _sample(tex: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Bilinear lookup of tex [T,T,3] at u (columns), v (rows) in [0,1] -> [N,3]."""
    h, w = tex.shape[:2]
    x = np.clip(u * w - 0.5, 0.0, w - 1.0)
    y = np.clip(v * h - 0.5, 0.0, h - 1.0)
    x0 = np.minimum(x.astype(np.int64), w - 2)
    y0 = np.minimum(y.astype(np.int64), h - 2)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    top = tex[y0, x0] * (1 - fx) + tex[y0, x0 + 1] * fx
    bot = tex[y0 + 1, x0] * (1 - fx) + tex[y0 + 1, x0 + 1] * fx
    return top * (1 - fy) + bot * fy


# -- analytic ray casting ---------------------------------------------------------------------
# Rays are o + t d with d = R^T K^-1 [u, v, 1] (not normalised), so the hit parameter t *is*
# the z-depth in the camera that cast the ray.

def _hit_box(o, d, prim, inside: bool):
    """Ray/oriented-box hit -> (t [N], face [N] int, uv [N,2], normal [N,3], uv extent [N,2]);
    t = inf on miss."""
    R = np.asarray(prim["rotation"], np.float64)            # box axes (columns) in world
    c = np.asarray(prim["center"], np.float64)
    half = np.asarray(prim["half"], np.float64)
    ol = (o - c) @ R                                        # [N,3] origins in box frame
    dl = d @ R
    dl = np.where(np.abs(dl) < 1e-12, 1e-12, dl)
    t1, t2 = (-half - ol) / dl, (half - ol) / dl
    tmin, tmax = np.minimum(t1, t2), np.maximum(t1, t2)
    t_in, t_out = tmin.max(axis=1), tmax.min(axis=1)
    if inside:
        t, axis = t_out, tmax.argmin(axis=1)
        ok = t_out > _EPS
    else:
        t, axis = t_in, tmin.argmax(axis=1)
        ok = (t_in <= t_out) & (t_in > _EPS)
    rows = np.arange(len(t))
    sign = np.sign(dl[rows, axis])
    face = 2 * axis + (sign > 0)
    p = ol + np.where(ok, t, 0.0)[:, None] * dl             # [N,3] hit in box frame
    q = (p + half) / (2 * half)                             # [N,3] in [0,1] across the box
    # Face coordinates: x-faces use (z, y), y-faces (x, z), z-faces (x, y); v runs along +y (down).
    ua = np.array([2, 0, 0])[axis]
    va = np.array([1, 2, 1])[axis]
    uv = np.stack([q[rows, ua], q[rows, va]], axis=1)
    n_local = np.zeros_like(p)
    n_local[rows, axis] = -sign                             # faces the incoming ray
    extent = np.stack([2 * half[ua], 2 * half[va]], axis=1)  # [N,2] world length of a unit of uv
    return np.where(ok, t, np.inf), face, uv, n_local @ R.T, extent


def _hit_sphere(o, d, prim):
    """Ray/sphere hit (outside) -> (t, face zeros, uv (longitude, colatitude), normal, uv extent)."""
    c = np.asarray(prim["center"], np.float64)
    r = float(prim["radius"])
    R = np.asarray(prim["rotation"], np.float64)
    oc = o - c
    a = np.einsum("ij,ij->i", d, d)
    b = np.einsum("ij,ij->i", oc, d)
    cc = np.einsum("ij,ij->i", oc, oc) - r * r
    disc = b * b - a * cc
    t = (-b - np.sqrt(np.maximum(disc, 0.0))) / a
    ok = (disc > 0) & (t > _EPS)
    n = (oc + np.where(ok, t, 0.0)[:, None] * d) / r        # [N,3] outward unit normal
    nl = n @ R
    u = np.arctan2(nl[:, 0], nl[:, 2]) / (2 * np.pi) + 0.5
    v = np.arccos(np.clip(nl[:, 1], -1.0, 1.0)) / np.pi
    extent = np.broadcast_to(np.array([2 * np.pi * r, np.pi * r]), (len(t), 2))
    return np.where(ok, t, np.inf), np.zeros(len(t), np.int64), np.stack([u, v], axis=1), n, extent


def raycast(desc: dict, origins: np.ndarray, dirs: np.ndarray,
            footprint: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Cast rays o + t d through the scene ``desc`` (synth.json content).

    origins, dirs: [N,3] world coordinates (dirs need not be unit). footprint: the angle one
    ray stands for (radians, e.g. 1/fx); textures are prefiltered (mipmapped) to the ray's
    footprint on the surface, so renders at any resolution are alias-free (0: finest level).
    Returns (t [N] float64 hit parameter in units of |d|, rgb [N,3] float32 in [0,1]).
    Raises FactoryError if a ray escapes (the scene must be closed)."""
    n = len(origins)
    best_t = np.full(n, np.inf)
    best_prim = np.full(n, -1)
    hits = []
    for i, prim in enumerate(desc["primitives"]):
        if prim["type"] == "sphere":
            h = _hit_sphere(origins, dirs, prim)
        else:
            h = _hit_box(origins, dirs, prim, inside=prim["type"] == "room")
        closer = h[0] < best_t
        best_t = np.where(closer, h[0], best_t)
        best_prim = np.where(closer, i, best_prim)
        hits.append(h)
    if not np.isfinite(best_t).all():
        raise FactoryError("synth scene is not closed: a ray hit nothing (camera outside the room?)")
    light = np.asarray(desc["light"], np.float64)
    light = light / np.linalg.norm(light)
    rgb = np.zeros((n, 3), np.float32)
    length = np.linalg.norm(dirs, axis=1)
    finest = int(np.log2(TEXTURE_SIZE // desc.get("texture_size", TEXTURE_SIZE)))   # mip levels skipped
    for i, (prim, (_, face, uv, normal, extent)) in enumerate(zip(desc["primitives"], hits)):
        sel = np.nonzero(best_prim == i)[0]
        if not len(sel):
            continue
        shade = desc["ambient"] + (1 - desc["ambient"]) * np.abs(normal[sel] @ light)   # [S]
        cos = np.abs(np.einsum("ij,ij->i", normal[sel], dirs[sel])) / length[sel]
        spot = best_t[sel] * length[sel] * footprint / np.maximum(cos, 0.25)         # [S] world size
        for f, spec in enumerate(prim["faces"]):
            m = face[sel] == f
            fs = sel[m]
            if not len(fs):
                continue
            pyramid = _mipmaps(desc["textures"][spec["texture"]])[finest:]
            u = _mirror(spec["offset"][0] + spec["scale"][0] * uv[fs, 0])
            v = _mirror(spec["offset"][1] + spec["scale"][1] * uv[fs, 1])
            texel = np.sqrt(extent[fs, 0] * extent[fs, 1] / (spec["scale"][0] * spec["scale"][1])) / pyramid[0].shape[0]
            level = np.log2(np.maximum(spot[m], 1e-12) / texel)
            rgb[fs] = _sample_mip(pyramid, u, v, level) * shade[m][:, None]
    return best_t, np.clip(rgb, 0.0, 1.0)


def camera_rays(K: np.ndarray, cam_from_world: np.ndarray, height: int, width: int,
                offsets: tuple[float, float] = (0.5, 0.5)) -> tuple[np.ndarray, np.ndarray]:
    """Rays of one OpenCV camera: pixel (u, v) -> K^-1 [u+ox, v+oy, 1] rotated into the world.

    Returns (origins [H*W,3], dirs [H*W,3]) with the camera-frame z of every dir equal to 1,
    so a hit parameter t is the z-depth. Row-major pixel order."""
    R, t = cam_from_world[:, :3], cam_from_world[:, 3]
    vv, uu = np.meshgrid(np.arange(height) + offsets[1], np.arange(width) + offsets[0], indexing="ij")
    pix = np.stack([uu, vv, np.ones_like(uu)], axis=-1).reshape(-1, 3)     # [H*W,3]
    d_cam = pix @ np.linalg.inv(K).T
    d_cam = d_cam / d_cam[:, 2:3]
    dirs = d_cam @ R                                          # R^T d_cam for row vectors
    origin = -R.T @ t
    return np.broadcast_to(origin, dirs.shape), dirs


def render_view(desc: dict, K: np.ndarray, cam_from_world: np.ndarray, height: int, width: int,
                supersample: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Exact render of one view -> (rgb float32 [H,W,3]: mipmapped textures, box-filtered over
    supersample^2 rays; depth float32 [H,W] z-depth at the pixel centres)."""
    K = np.asarray(K, np.float64)
    cfw = np.asarray(cam_from_world, np.float64)
    s = int(supersample or desc.get("supersample", 1))
    pixel_angle = 1.0 / np.sqrt(K[0, 0] * K[1, 1])
    o, d = camera_rays(K, cfw, height, width)
    t, rgb = raycast(desc, o, d, pixel_angle)
    if s > 1:
        acc = np.zeros((height * width, 3), np.float64)
        for j in range(s):
            for i in range(s):
                o, d = camera_rays(K, cfw, height, width, ((i + 0.5) / s, (j + 0.5) / s))
                acc += raycast(desc, o, d, pixel_angle / s)[1]
        rgb = (acc / (s * s)).astype(np.float32)
    return rgb.reshape(height, width, 3), t.reshape(height, width).astype(np.float32)


# -- scene layouts and camera paths -------------------------------------------------------------

def _rot_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def look_at(eye, target, roll: float = 0.0) -> np.ndarray:
    """OpenCV cam_from_world [3,4] at ``eye`` looking at ``target``, world y down, roll in radians."""
    eye, target = np.asarray(eye, np.float64), np.asarray(target, np.float64)
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(np.array([0.0, 1.0, 0.0]), z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c, s = np.cos(roll), np.sin(roll)
    x, y = c * x + s * y, -s * x + c * y
    R = np.stack([x, y, z])                                   # rows: camera axes in world
    return np.concatenate([R, (-R @ eye)[:, None]], axis=1)


def _faces(rng, n_faces: int, n_textures: int, scale: float = 1.0) -> list[dict]:
    """Per-face texture choice plus a random crop (offset, scale) so no two faces look alike."""
    return [{"texture": int(rng.integers(n_textures)),
             "offset": rng.uniform(0.0, 1.0, 2).round(4).tolist(),
             "scale": (scale * rng.uniform(0.55, 1.0, 2)).round(4).tolist()} for _ in range(n_faces)]


def describe(layout: str = "room", seed: int = 0, supersample: int = 2, texture_size: int = TEXTURE_SIZE) -> dict:
    """The analytic scene (synth.json content) for ``layout`` and ``seed``; no cameras.

    texture_size: the finest texture resolution used (a power of two <= 512; smaller gives
    smoother surfaces, e.g. for NeRF tests at tiny image sizes)."""
    if texture_size not in [TEXTURE_SIZE >> k for k in range(7)]:
        raise FactoryError(f"synth texture size {texture_size}: use a power of two from 8 to {TEXTURE_SIZE}")
    if layout not in LAYOUTS:
        raise FactoryError(f"synth layout {layout!r}: unknown (use one of {', '.join(LAYOUTS)})")
    rng = np.random.default_rng([seed, LAYOUTS.index(layout)])
    photos = [f"photo:{p}" for p in rng.permutation(PHOTOS)]
    textures = photos + [f"noise:{seed * 16 + k}" for k in range(2)]
    floor_y = ROOM_HALF[1]
    prims = [{"type": "room", "center": [0.0, 0.0, 0.0], "half": list(ROOM_HALF),
              "rotation": np.eye(3).tolist(), "faces": _faces(rng, 6, len(textures), scale=2.0)}]
    if layout == "forward":
        spots = [(-0.35, 0.35), (0.3, 0.15), (0.0, 0.55), (0.4, 0.6), (-0.3, -0.05)]
    else:
        angles = rng.permutation(5) * 2 * np.pi / 5 + rng.uniform(0, 2 * np.pi)
        radii = rng.uniform(0.12, 0.3, 5)
        spots = list(zip(radii * np.cos(angles), radii * np.sin(angles)))
    for k, (x, z) in enumerate(spots):
        if k % 2 == 0:
            half = rng.uniform(0.06, 0.13, 3)
            prims.append({"type": "box", "center": [x, floor_y - half[1], z], "half": half.round(4).tolist(),
                          "rotation": _rot_y(rng.uniform(0, np.pi)).tolist(),
                          "faces": _faces(rng, 6, len(textures))})
        else:
            r = float(rng.uniform(0.06, 0.11))
            lift = float(rng.choice([0.0, rng.uniform(0.1, 0.25)]))   # resting or floating
            prims.append({"type": "sphere", "center": [x, floor_y - r - lift, z], "radius": round(r, 4),
                          "rotation": _rot_y(rng.uniform(0, 2 * np.pi)).tolist(),
                          "faces": _faces(rng, 1, len(textures), scale=2.0)})
    return {"version": SYNTH_VERSION, "layout": layout, "seed": seed, "supersample": supersample,
            "texture_size": texture_size,
            "light": [0.4, -1.0, 0.3], "ambient": 0.45, "textures": textures, "primitives": prims}


def camera_path(layout: str, n_views: int, seed: int = 0) -> np.ndarray:
    """Handheld-like camera path -> [V,3,4] OpenCV cam_from_world (seeded jitter)."""
    rng = np.random.default_rng([seed, 7, LAYOUTS.index(layout)])
    poses = []
    for i in range(n_views):
        f = i / max(n_views - 1, 1)
        if layout == "forward":
            eye = np.array([0.5 * f - 0.25, -0.1 + 0.15 * np.sin(3 * np.pi * f), -0.75])
            target = np.array([0.0, 0.15, 0.6])
        else:
            # room: ~12 degrees between neighbours (an arc of at most 150 degrees); objects: a full orbit
            span = 2 * np.pi * (1 - 1 / n_views) if layout == "objects" else np.deg2rad(min(150, 12 * (n_views - 1)))
            a = -0.5 * span + span * f
            eye = np.array([0.7 * np.sin(a), 0.1 - 0.08 * np.cos(2 * np.pi * f), -0.7 * np.cos(a)])
            target = np.array([0.0, 0.4, 0.0])
        eye = eye + rng.normal(0, 0.02, 3)
        target = target + rng.normal(0, 0.04, 3)
        poses.append(look_at(eye, target, roll=float(rng.normal(0, np.deg2rad(2)))))
    return np.stack(poses)


def intrinsics(width: int, height: int, hfov_deg: float = 60.0) -> np.ndarray:
    """Pinhole K [3,3] with square pixels and the principal point at the image centre."""
    f = 0.5 * width / np.tan(np.deg2rad(hfov_deg) / 2)
    return np.array([[f, 0.0, width / 2], [0.0, f, height / 2], [0.0, 0.0, 1.0]])


# -- files on disk ------------------------------------------------------------------------------

def make_scene(root: str | Path, name: str, layout: str = "room", n_views: int | None = None,
               width: int = 320, height: int = 240, seed: int = 0, supersample: int = 2,
               texture_size: int = TEXTURE_SIZE, force: bool = False, progress: bool = False) -> Scene:
    """Create the procedural scene folder ``root`` (e.g. WORKSPACE/scenes/<name>) -> its Scene.

    n_views defaults to 12 (room, forward) or 24 (objects). The folder is written next to
    ``root`` first and swapped in at the end, so a failure leaves an existing scene intact;
    an existing scene is only replaced with ``force``."""
    root = Path(root)
    if (root / "scene.json").exists() and not force:
        raise FactoryError(f"{root}: scene {name!r} exists; pass --force to replace it")
    if width < 8 or height < 8:
        raise FactoryError(f"synth size {width}x{height}: too small (at least 8x8)")
    n_views = int(n_views or (24 if layout == "objects" else 12))
    if n_views < 3:
        raise FactoryError(f"synth views {n_views}: need at least 3")
    desc = describe(layout, seed, supersample, texture_size)
    poses = camera_path(layout, n_views, seed)
    K = intrinsics(width, height)
    tmp = root.with_name(f".{root.name}.tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    (tmp / "images").mkdir(parents=True)
    (tmp / "depth").mkdir()
    import cv2

    from common.progress import Progress
    frames, zmin, zmax = [], np.inf, 0.0
    for i in Progress(f"synth {name}", n_views, "view", enabled=progress).iterate(range(n_views)):
        rgb, depth = render_view(desc, K, poses[i], height, width)
        img = np.round(rgb * 255).astype(np.uint8)
        cv2.imwrite(str(tmp / "images" / f"{i:04d}.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        np.save(tmp / "depth" / f"{i:04d}.npy", depth)
        zmin, zmax = min(zmin, float(depth.min())), max(zmax, float(depth.max()))
        frames.append(Frame(file=f"images/{i:04d}.png", source_name=f"{i:04d}.png", width=width,
                            height=height, K=K.copy(), cam_from_world=poses[i]))
    (tmp / "synth.json").write_text(json.dumps(desc, indent=1))
    Scene(name=name, root=tmp, frames=frames, near=0.9 * zmin, far=1.1 * zmax).save()
    if root.exists():
        shutil.rmtree(root)
    tmp.rename(root)
    return Scene.load(root)


def load_description(root: str | Path) -> dict:
    path = Path(root) / "synth.json"
    if not path.is_file():
        raise FactoryError(f"{root}: not a procedural scene (no synth.json); create it with `nsf synth`")
    return json.loads(path.read_text())


def load_depth(root: str | Path, i: int) -> np.ndarray:
    """Exact z-depth of frame i, float32 [H,W] (normalized units)."""
    return np.load(Path(root) / "depth" / f"{i:04d}.npy")


class SynthRenderer:
    """Exact renderer of a procedural scene (the Renderer protocol of docs/interfaces.md)."""

    version = "exact"

    def __init__(self, desc: dict):
        self.desc = desc

    @classmethod
    def from_scene(cls, root: str | Path) -> "SynthRenderer":
        return cls(load_description(root))

    def render_views(self, K, cam_from_world, height: int, width: int) -> dict:
        """K [V,3,3], cam_from_world [V,3,4] (arrays or tensors; pixels, scene units) ->
        {"rgb" [V,H,W,3], "depth" [V,H,W] z-depth, "ao" [V,H,W] ones, "inverse_depth_std" [V,H,W]
        zeros (every ray ends on one opaque surface)}: float32 CPU tensors."""
        import torch
        K = np.asarray(K.cpu() if hasattr(K, "cpu") else K, np.float64).reshape(-1, 3, 3)
        cfw = np.asarray(cam_from_world.cpu() if hasattr(cam_from_world, "cpu") else cam_from_world,
                         np.float64).reshape(-1, 3, 4)
        views = [render_view(self.desc, k, p, height, width) for k, p in zip(K, cfw)]
        rgb = torch.from_numpy(np.stack([v[0] for v in views]))
        depth = torch.from_numpy(np.stack([v[1] for v in views]))
        return {"rgb": rgb, "depth": depth, "ao": torch.ones_like(depth), "inverse_depth_std": torch.zeros_like(depth)}
