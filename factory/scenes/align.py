"""Compare two sets of camera poses of the same images (e.g. SfM against ground truth).

Poses are OpenCV ``cam_from_world`` [N,3,4]. Two reconstructions of one capture differ by a
similarity (scale, rotation, translation), so errors are measured after aligning one to the
other: camera-centre errors in the units of the reference, rotation errors in degrees.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from factory.scene import camera_centers


@dataclass
class Similarity:
    """x_dst = scale * rotation @ x_src + translation."""
    scale: float
    rotation: np.ndarray      # [3,3]
    translation: np.ndarray   # [3]

    def apply(self, points: np.ndarray) -> np.ndarray:
        return self.scale * points @ self.rotation.T + self.translation


def umeyama(src: np.ndarray, dst: np.ndarray) -> Similarity:
    """Least-squares similarity mapping points src [N,3] onto dst [N,3] (Umeyama 1991)."""
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - mu_s, dst - mu_d
    cov = b.T @ a / len(src)                          # [3,3]
    U, S, Vt = np.linalg.svd(cov)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    var_s = (a ** 2).sum() / len(src)
    scale = float(np.trace(np.diag(S) @ D) / var_s) if var_s > 0 else 1.0
    return Similarity(scale, R, mu_d - scale * R @ mu_s)


def rotation_angle_deg(R: np.ndarray) -> np.ndarray:
    """Angle of rotation matrices [...,3,3] in degrees."""
    cos = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def pose_errors(est: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray, Similarity]:
    """Align est's camera centres to ref's (similarity) -> (centre errors [N] in ref units,
    rotation errors [N] in degrees, the similarity)."""
    sim = umeyama(camera_centers(est), camera_centers(ref))
    centre = np.linalg.norm(sim.apply(camera_centers(est)) - camera_centers(ref), axis=1)
    # In ref's world, est's camera-to-world rotation becomes sim.rotation @ R_est^T.
    R_est_c2w = np.transpose(est[:, :, :3], (0, 2, 1))
    diff = ref[:, :, :3] @ (sim.rotation @ R_est_c2w)       # R_ref_c2w^T @ aligned est  [N,3,3]
    return centre, rotation_angle_deg(diff), sim


def camera_extent(cam_from_world: np.ndarray) -> float:
    """Largest distance between two camera centres (the capture's size)."""
    C = camera_centers(cam_from_world)
    return float(np.linalg.norm(C[:, None] - C[None], axis=-1).max())


def from_camera_to_world(R_c2w: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """cam_from_world [N,3,4] from camera-to-world rotations [N,3,3] and camera centres [N,3]."""
    R = np.transpose(R_c2w, (0, 2, 1))
    return np.concatenate([R, -np.einsum("nij,nj->ni", R, centres)[:, :, None]], axis=2)
