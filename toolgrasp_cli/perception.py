"""Perception (paper Sec. III-C): depth image -> cloud -> crop to the cell -> clusters -> box -> state.

Pure numpy / scikit-learn: the camera model comes in as matrices, the shelf as its config, so every
step can be tested without a simulator. The state is never read from ground truth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from sklearn.cluster import KMeans

from toolgrasp_cli.config import CameraConfig, PerceptionConfig, ShelfConfig
from toolgrasp_cli.state import ObjectState, wrap_half_turn

Cloud = NDArray[np.float32]


def fit_box(points: NDArray[np.floating]) -> ObjectState:
    """The smallest box enclosing ``points`` whose axes are the principal components of the cloud
    projected on the floor (paper Sec. III-C); ``h`` is the top of the cloud above the floor.

    The first principal axis gives ``theta`` (wrapped to (-pi/2, pi/2]) and ``d``; the second ``w``.
    The centre is the middle of the extents along those axes, not the centroid, so that a cloud
    seen from one side still gives the box's middle.
    """
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 3:
        raise ValueError(f"fit_box needs an (N>=3, 3) array of points, got shape {pts.shape}")
    xy = pts[:, :2]
    mean = xy.mean(axis=0)
    cov = np.cov((xy - mean).T)
    evals, evecs = np.linalg.eigh(cov)
    axis1 = evecs[:, int(np.argmax(evals))]
    theta = float(wrap_half_turn(np.arctan2(axis1[1], axis1[0])))
    c, s = np.cos(theta), np.sin(theta)
    u = (xy - mean) @ np.array([c, s])
    v = (xy - mean) @ np.array([-s, c])
    u0, u1 = float(u.min()), float(u.max())
    v0, v1 = float(v.min()), float(v.max())
    uc, vc = (u0 + u1) / 2, (v0 + v1) / 2
    cx = mean[0] + c * uc - s * vc
    cy = mean[1] + s * uc + c * vc
    h = float(max(pts[:, 2].max(), 0.0))
    return ObjectState(float(cx), float(cy), theta, h, v1 - v0, u1 - u0)


@dataclass(frozen=True)
class CameraModel:
    """Pinhole model of the simulated camera: view and projection matrices (OpenGL, column-major
    as PyBullet returns them, stored here as row-major 4x4 numpy arrays)."""

    view: NDArray[np.float64]
    proj: NDArray[np.float64]
    width_px: int
    height_px: int
    near: float
    far: float

    @classmethod
    def from_config(cls, cam: CameraConfig) -> CameraModel:
        """The same matrices ``computeViewMatrix`` / ``computeProjectionMatrixFOV`` give."""
        eye = np.asarray(cam.position, dtype=float)
        target = np.asarray(cam.target, dtype=float)
        up = np.array([0.0, 0.0, 1.0])
        f = target - eye
        f /= np.linalg.norm(f)
        s = np.cross(f, up)
        s /= np.linalg.norm(s)
        u = np.cross(s, f)
        view = np.eye(4)
        view[0, :3], view[1, :3], view[2, :3] = s, u, -f
        view[:3, 3] = -view[:3, :3] @ eye
        aspect = cam.width_px / cam.height_px
        vfov = 2 * np.arctan(np.tan(np.radians(cam.hfov_deg) / 2) / aspect)
        t = 1.0 / np.tan(vfov / 2)
        n, fa = cam.near, cam.far
        proj = np.zeros((4, 4))
        proj[0, 0], proj[1, 1] = t / aspect, t
        proj[2, 2], proj[2, 3] = (fa + n) / (n - fa), 2 * fa * n / (n - fa)
        proj[3, 2] = -1.0
        return cls(view, proj, cam.width_px, cam.height_px, n, fa)

    @property
    def vfov_deg(self) -> float:
        return float(np.degrees(2 * np.arctan(1.0 / self.proj[1, 1])))

    def depth_from_buffer(self, zbuf: NDArray[np.floating]) -> NDArray[np.float64]:
        """Metric depth along the optical axis from an OpenGL depth buffer in [0, 1]."""
        z = np.asarray(zbuf, dtype=float)
        n, f = self.near, self.far
        return f * n / (f - (f - n) * z)

    def buffer_from_depth(self, depth: NDArray[np.floating]) -> NDArray[np.float64]:
        n, f = self.near, self.far
        return (f - f * n / np.asarray(depth, dtype=float)) / (f - n)

    def unproject(self, zbuf: NDArray[np.floating]) -> NDArray[np.float64]:
        """Depth buffer (H, W) -> points (H*W, 3) in the shelf frame; background gives far points.

        PyBullet's tiny renderer samples pixel (u, v) at its corner, so the NDC coordinates use
        ``u`` and ``v + 1`` rather than the pixel centre (REFERENCE.md: the centre biases heights
        by 1-2 mm).
        """
        h, w = self.height_px, self.width_px
        u = np.arange(w, dtype=float)
        v = np.arange(h, dtype=float)
        uu, vv = np.meshgrid(u, v)
        x_ndc = 2.0 * uu / w - 1.0
        y_ndc = 1.0 - 2.0 * (vv + 1.0) / h
        z_ndc = 2.0 * np.asarray(zbuf, dtype=float).reshape(h, w) - 1.0
        ndc = np.stack([x_ndc, y_ndc, z_ndc, np.ones_like(x_ndc)], axis=-1).reshape(-1, 4)
        inv = np.linalg.inv(self.proj @ self.view)
        world = ndc @ inv.T
        return world[:, :3] / world[:, 3:4]


def add_depth_noise(
    depth: NDArray[np.floating], cam: CameraConfig, rng: np.random.Generator
) -> NDArray[np.float64]:
    """Kinect axial noise: sigma_z = a + b (z - 0.4)^2 (Nguyen et al. 2012)."""
    z = np.asarray(depth, dtype=float)
    sigma = cam.noise_a + cam.noise_b * (z - 0.4) ** 2
    return z + rng.normal(0.0, 1.0, size=z.shape) * sigma


def crop_to_cell(points: NDArray[np.floating], shelf: ShelfConfig, margin: float) -> Cloud:
    """Keep points strictly inside the cell, ``margin`` away from its floor, walls, back, ceiling.

    The open front is not a surface: points may overhang it (``x < 0``) by up to 10 cm as long as
    they are above the floor's height, so an object sticking out of the cell is still seen whole.
    """
    p = np.asarray(points, dtype=float)
    ok = np.all(np.isfinite(p), axis=1)
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    ok &= (x > -0.10) & (x < shelf.cell_depth - margin)
    ok &= np.abs(y) < shelf.cell_width / 2 - margin
    ok &= (z > margin) & (z < shelf.cell_height - margin)
    return p[ok].astype(np.float32)


def voxel_downsample(points: NDArray[np.floating], voxel: float) -> Cloud:
    """One point (the first seen) per voxel: even density for clustering and grasping."""
    p = np.asarray(points, dtype=float)
    if len(p) == 0:
        return p.astype(np.float32).reshape(0, 3)
    keys = np.floor(p / voxel).astype(np.int64)
    _, idx = np.unique(keys, axis=0, return_index=True)
    return p[np.sort(idx)].astype(np.float32)


def cluster(points: Cloud, cfg: PerceptionConfig, seed: int = 0) -> list[Cloud]:
    """k-means clusters of the cropped cloud (paper Sec. III-C), largest first.

    k is chosen as the smallest number of clusters whose members are each spatially compact
    (a split of one object into two halves touching each other is merged back); with one object
    on the shelf, as in the paper, the result is one cluster.
    """
    if len(points) < cfg.min_cluster_points:
        return []
    best: list[Cloud] = [points]
    for k in range(2, cfg.n_clusters_max + 1):
        if len(points) < k * cfg.min_cluster_points:
            break
        km = KMeans(n_clusters=k, n_init=3, random_state=seed).fit(points)
        parts = [points[km.labels_ == i] for i in range(k)]
        if min(_gap(parts[i], parts[j]) for i in range(k) for j in range(i + 1, k)) < 0.015:
            break  # touching parts: one object split in two, keep the coarser clustering
        best = parts
    best = [c for c in best if len(c) >= cfg.min_cluster_points]
    return sorted(best, key=len, reverse=True)


def _gap(a: Cloud, b: Cloud) -> float:
    """Smallest distance between two clouds (subsampled for speed)."""
    from scipy.spatial import cKDTree

    sa = a[:: max(1, len(a) // 400)]
    d, _ = cKDTree(b).query(sa, k=1)
    return float(d.min())


@dataclass(frozen=True)
class Perception:
    """Result of perceiving the cell: target cloud and its state, or why there is none."""

    cloud: Cloud
    state: ObjectState | None
    reason: str = ""
    n_clusters: int = 0


def perceive(
    zbuf: NDArray[np.floating],
    camera: CameraModel,
    shelf: ShelfConfig,
    cfg: PerceptionConfig,
    *,
    noise: tuple[CameraConfig, np.random.Generator] | None = None,
) -> Perception:
    """The whole pipeline from a depth buffer. ``noise`` adds sensor noise before unprojection."""
    if noise is not None:
        cam_cfg, rng = noise
        depth = camera.depth_from_buffer(zbuf)
        depth = add_depth_noise(depth, cam_cfg, rng)
        zbuf = camera.buffer_from_depth(np.clip(depth, camera.near, camera.far))
    pts = camera.unproject(zbuf)
    cropped = crop_to_cell(pts, shelf, cfg.crop_margin)
    down = voxel_downsample(cropped, cfg.voxel)
    clusters = cluster(down, cfg)
    if not clusters:
        return Perception(np.zeros((0, 3), np.float32), None, "no object seen in the cell", 0)
    target = clusters[0]  # one object on the shelf (paper Sec. III-C): the largest cluster
    return Perception(target, fit_box(target), "", len(clusters))
