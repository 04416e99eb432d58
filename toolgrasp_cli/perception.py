"""Perception (paper Sec. III-C): depth image -> cloud -> crop to the cell -> clusters -> box -> state.

Pure numpy / scikit-learn: the camera model comes in as matrices, the shelf as its config, so every
step can be tested without a simulator. The state is never read from ground truth.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from toolgrasp_cli.config import CameraConfig, PerceptionConfig, ShelfConfig
from toolgrasp_cli.state import ObjectState, wrap_half_turn

Cloud = NDArray[np.float32]


def fit_box(points: NDArray[np.floating], refine_deg: float = 45.0) -> ObjectState:
    """The smallest box enclosing ``points`` with axes near the principal components of the cloud
    projected on the floor (paper Sec. III-C); ``h`` is the top of the cloud above the floor.

    A camera sees only the front and top of an object, so the principal axes of the visible points
    can be far off the object's sides: a box seen at 45 degrees shows two sides of unequal length,
    an L whose principal axis leans towards the longer arm by up to 20 degrees, and the duck's
    card behind the duck leaves the axes of the pair to chance. The yaw is therefore the smallest
    enclosing rectangle within ``refine_deg`` of the principal axis, by default every yaw (a
    rectangle repeats every quarter turn), ties resolved towards the principal axis
    (docs/design.md). The first axis gives ``theta`` (wrapped to (-pi/2, pi/2]) and ``d``; the
    second ``w``. The centre is the middle of the extents, not the centroid.
    """
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 3:
        raise ValueError(f"fit_box needs an (N>=3, 3) array of points, got shape {pts.shape}")
    xy = pts[:, :2]
    mean = np.array([xy[:, 0].mean(), xy[:, 1].mean()])
    d = np.ascontiguousarray((xy - mean).T)  # (2, N)
    dx, dy = d
    # The first principal axis of the 2 x 2 covariance, in closed form (modulo a half turn).
    theta0 = 0.5 * float(np.arctan2(2 * np.dot(dx, dy), np.dot(dx, dx) - np.dot(dy, dy)))
    if refine_deg > 0:
        cand = theta0 + _yaw_offsets(refine_deg)
        c, s = np.cos(cand), np.sin(cand)
        d = d[:, _off_octagon(d)]  # the extents need only the points that can be extreme
        u = np.stack([c, s], axis=1) @ d  # one product gives every candidate's projections
        v = np.stack([-s, c], axis=1) @ d
        area = (u.max(axis=1) - u.min(axis=1)) * (v.max(axis=1) - v.min(axis=1))
        # Ties (flat minimum) resolve towards the principal axis.
        area = area * (1 + 1e-4 * np.abs(cand - theta0))
        theta0 = float(cand[int(np.argmin(area))])
    theta = float(wrap_half_turn(theta0))
    c, s = np.cos(theta), np.sin(theta)
    u = (xy - mean) @ np.array([c, s])
    v = (xy - mean) @ np.array([-s, c])
    u0, u1 = _robust_range(u)
    v0, v1 = _robust_range(v)
    if u1 - u0 < v1 - v0:  # keep d the extent along the first (longer) axis
        theta = float(wrap_half_turn(theta + np.pi / 2))
        c, s = np.cos(theta), np.sin(theta)
        u0, u1, v0, v1 = v0, v1, -u1, -u0
    uc, vc = (u0 + u1) / 2, (v0 + v1) / 2
    cx = mean[0] + c * uc - s * vc
    cy = mean[1] + s * uc + c * vc
    h = (
        float(max(_quantiles(pts[:, 2], (1 - TRIM,))[0], 0.0))
        if len(pts) >= 50
        else float(pts[:, 2].max())
    )
    return ObjectState(float(cx), float(cy), theta, h, v1 - v0, u1 - u0)


def hidden_faces(
    points: NDArray[np.floating],
    state: ObjectState,
    eye: NDArray[np.floating],
    shelf: ShelfConfig,
    *,
    band: float,
    edge: float,
    share: float,
) -> tuple[str, ...]:
    """The faces of the box ``state`` fitted to ``points`` that the camera at ``eye`` could not
    see: where the cloud ends only because the shelf's front frame hides the rest.

    The cell is seen through its open front (the plane ``x = 0``); a board edge of that opening
    hides what lies beyond it when the camera is outside the board's plane (a camera above the
    ceiling cannot see the upper back of the cell). A point whose ray passes within ``edge`` of
    such an edge (in that plane; about one voxel of the cloud) lies on the sight boundary: the
    object may go on unseen behind it. A face of the box (the points within ``band`` of it) is
    *hidden* when more than ``share`` of its points lie on that boundary: its extent is then a
    lower bound, not a measurement. Faces are named ``top``, ``+d``/``-d`` (the ends along the
    first axis, ``theta``) and ``+w``/``-w``. Pure geometry of the camera and the known shelf,
    never the simulator's truth; the defaults are ``[perception]`` in ``configs/world.toml``.
    """
    pts = np.asarray(points, dtype=np.float64)
    ex, ey, ez = (float(v) for v in eye)
    if ex >= 0 or len(pts) == 0:
        return ()
    t = -ex / (pts[:, 0] - ex)  # where each point's ray crosses the front plane x = 0
    y0 = ey + t * (pts[:, 1] - ey)
    z0 = ez + t * (pts[:, 2] - ez)
    half, top = shelf.cell_width / 2, shelf.cell_height
    gaps = [
        gap
        for gap, hides in (
            (top - z0, ez > top),
            (z0, ez < 0),
            (half - y0, ey > half),
            (half + y0, ey < -half),
        )
        if hides
    ]
    if not gaps:
        return ()
    cut = np.minimum.reduce(gaps) < edge
    if not cut.any():
        return ()
    c, s = np.cos(state.theta), np.sin(state.theta)
    dx, dy = pts[:, 0] - state.x, pts[:, 1] - state.y
    u, v, z = dx * c + dy * s, -dx * s + dy * c, pts[:, 2]
    faces = (  # name, the points on the face
        ("top", z > state.h - band),
        ("+d", u > state.d / 2 - band),
        ("-d", u < -state.d / 2 + band),
        ("+w", v > state.w / 2 - band),
        ("-w", v < -state.w / 2 + band),
    )
    return tuple(f for f, on in faces if on.any() and float(cut[on].mean()) > share)


TRIM = 0.01
"""Fraction of points trimmed at each end of an extent: depth noise smears a box's edges outwards
by a few sigma; trimming 1% at each end and rescaling for the uniform spread of the surface
points keeps extents within about 2 mm of the truth (tests/test_perception.py)."""


def _off_octagon(d: NDArray[np.float64]) -> NDArray[np.bool_]:
    """The points of ``d`` (2, N) not strictly inside the octagon of the cloud's extreme points
    in eight directions (Akl-Toussaint): a point strictly inside the cloud's convex hull is
    extreme in no direction, so every extent is the same over the rest (usually an eighth).
    A point within 1e-12 of an edge is kept, so rounding cannot drop an extreme one."""
    proj = _DIRECTIONS_4 @ d
    ext = np.concatenate([proj.argmax(axis=1), proj.argmin(axis=1)])  # 0..315 deg, CCW
    v = d[:, ext]
    e = v[:, _NEXT_VERTEX] - v
    edge = (e != 0).any(axis=0)
    keep = np.ones(d.shape[1], dtype=bool)
    if edge.sum() < 3:  # a degenerate cloud (a line): keep everything
        return keep
    normal = np.stack([-e[1, edge], e[0, edge]], axis=1)  # inward, for the CCW octagon
    offset = (normal * v[:, edge].T).sum(axis=1) + 1e-12
    keep = ~((normal @ d) > offset[:, None]).all(axis=0)
    keep[ext] = True
    return keep


_NEXT_VERTEX = [1, 2, 3, 4, 5, 6, 7, 0]

_DIRECTIONS_4 = np.array([[1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [-1.0, 1.0]])
"""Directions 0, 45, 90 and 135 degrees (unnormalised): their maxima and then their minima are
the octagon's vertices in counter-clockwise order."""


@functools.cache
def _yaw_offsets(refine_deg: float) -> NDArray[np.float64]:
    """The refinement's candidate yaw offsets: every 0.25 deg within +-``refine_deg``."""
    return np.radians(np.linspace(-refine_deg, refine_deg, 4 * int(refine_deg) + 1))


def _quantiles(u: NDArray[np.float64], qs: tuple[float, ...]) -> list[float]:
    """``np.quantile(u, qs)`` (linear interpolation) from one partial sort."""
    n = len(u)
    pos = [q * (n - 1) for q in qs]
    ks = sorted({int(k) for p in pos for k in (np.floor(p), min(np.floor(p) + 1, n - 1))})
    part = np.partition(u, ks)
    out = []
    for p in pos:
        lo = int(np.floor(p))
        hi = min(lo + 1, n - 1)
        out.append(float(part[lo] + (part[hi] - part[lo]) * (p - lo)))
    return out


def _robust_range(u: NDArray[np.float64]) -> tuple[float, float]:
    if len(u) < 50:
        return float(u.min()), float(u.max())
    lo, hi = _quantiles(u, (TRIM, 1 - TRIM))
    pad = (hi - lo) * TRIM / (1 - 2 * TRIM)
    return float(lo - pad), float(hi + pad)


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

    def unproject(
        self, zbuf: NDArray[np.floating], mask: NDArray[np.bool_] | None = None
    ) -> NDArray[np.float64]:
        """Depth buffer (H, W) -> points (H*W, 3) in the shelf frame (only the ``mask`` pixels
        when given, in row-major order); background gives far points."""
        zz = np.asarray(zbuf, dtype=float).reshape(self.height_px, self.width_px)
        if mask is None:
            mask = np.ones_like(zz, dtype=bool)
        rows, cols = np.nonzero(np.asarray(mask, dtype=bool).reshape(zz.shape))
        return self.unproject_pixels(cols, rows, zz[rows, cols])

    def unproject_pixels(
        self, u: NDArray[np.integer], v: NDArray[np.integer], zbuf: NDArray[np.floating]
    ) -> NDArray[np.float64]:
        """Pixels (column ``u``, row ``v``) with depth-buffer values -> points (N, 3), shelf frame.

        PyBullet's tiny renderer samples pixel (u, v) at its corner, so the NDC coordinates use
        ``u`` and ``v + 1`` rather than the pixel centre (measured: the centre biases heights by
        1-2 mm).
        """
        x_ndc = 2.0 * np.asarray(u, dtype=float) / self.width_px - 1.0
        y_ndc = 1.0 - 2.0 * (np.asarray(v, dtype=float) + 1.0) / self.height_px
        z_ndc = 2.0 * np.asarray(zbuf, dtype=float) - 1.0
        ndc = np.stack([x_ndc, y_ndc, z_ndc, np.ones_like(x_ndc)], axis=-1)
        world = ndc @ self._inverse.T
        return world[:, :3] / world[:, 3:4]

    @functools.cached_property
    def _inverse(self) -> NDArray[np.float64]:
        """(projection x view)^-1: normalized device coordinates to the shelf frame."""
        return np.asarray(np.linalg.inv(self.proj @ self.view), dtype=np.float64)

    def project(self, points: NDArray[np.floating]) -> NDArray[np.float64]:
        """Points (N, 3) -> pixel coordinates (N, 2) as (u, v) (the inverse of ``unproject``)."""
        p = np.asarray(points, dtype=float)
        clip = np.column_stack([p, np.ones(len(p))]) @ (self.proj @ self.view).T
        ndc = clip[:, :3] / clip[:, 3:4]
        u = (ndc[:, 0] + 1.0) * self.width_px / 2
        v = (1.0 - ndc[:, 1]) * self.height_px / 2 - 1.0
        return np.column_stack([u, v])


def cell_roi(camera: CameraModel, shelf: ShelfConfig) -> tuple[int, int, int, int]:
    """Rows r0:r1 and columns c0:c1 of the image the cell (and 10 cm in front of it) projects to:
    the robot knows where the shelf is, so nothing outside this window is looked at."""
    xs = (-0.10, shelf.cell_depth)
    ys = (-shelf.cell_width / 2, shelf.cell_width / 2)
    zs = (0.0, shelf.cell_height)
    corners = np.array([[x, y, z] for x in xs for y in ys for z in zs])
    uv = camera.project(corners)
    c0 = int(np.clip(np.floor(uv[:, 0].min()) - 2, 0, camera.width_px))
    c1 = int(np.clip(np.ceil(uv[:, 0].max()) + 3, 0, camera.width_px))
    r0 = int(np.clip(np.floor(uv[:, 1].min()) - 2, 0, camera.height_px))
    r1 = int(np.clip(np.ceil(uv[:, 1].max()) + 3, 0, camera.height_px))
    return r0, r1, c0, c1


def depth_sigma(depth: NDArray[np.floating], cam: CameraConfig) -> NDArray[np.floating]:
    """Kinect axial noise: sigma_z = a + b (z - 0.4)^2 (Nguyen et al. 2012)."""
    return cam.noise_a + cam.noise_b * (depth - 0.4) ** 2


def add_depth_noise(
    depth: NDArray[np.floating], cam: CameraConfig, rng: np.random.Generator
) -> NDArray[np.float32]:
    """The depth with Kinect-like axial noise drawn from ``rng`` (float32, as sensors give it)."""
    z = np.asarray(depth, dtype=np.float32)
    return z + rng.standard_normal(z.shape, dtype=np.float32) * depth_sigma(z, cam)


def crop_to_cell(points: NDArray[np.floating], shelf: ShelfConfig, margin: float) -> Cloud:
    """Keep points strictly inside the cell, ``margin`` away from its floor, walls, back, ceiling.

    The open front is not a surface: points may overhang it (``x < 0``) by up to 10 cm as long as
    they are above the floor's height, so an object sticking out of the cell is still seen whole.
    """
    p = np.asarray(points, dtype=float)
    return p[_in_cell(p[:, 0], p[:, 1], p[:, 2], shelf, margin)].astype(np.float32)


def _in_cell(
    x: NDArray[np.floating],
    y: NDArray[np.floating],
    z: NDArray[np.floating],
    shelf: ShelfConfig,
    margin: float,
) -> NDArray[np.bool_]:
    """The mask of :func:`crop_to_cell` from the coordinates' columns (False for NaN)."""
    ok = (x > -0.10) & (x < shelf.cell_depth - margin)
    ok &= np.abs(y) < shelf.cell_width / 2 - margin
    ok &= (z > margin) & (z < shelf.cell_height - margin)
    return ok


def _col_range(a: NDArray[Any]) -> tuple[NDArray[Any], NDArray[Any]]:
    """``a.min(axis=0), a.max(axis=0)`` of an (N, k) array from one transposed copy: numpy's
    reductions over the long, strided axis are ten times slower for k = 3."""
    t = a.T.copy()
    return t.min(axis=1), t.max(axis=1)


def _cell_index(
    keys: NDArray[np.int64], border: int = 0
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Integer cell coordinates (N, 3) -> each point's flat index into the smallest dense grid
    that holds them with ``border`` free cells on every side, and that grid's shape."""
    lo, hi = _col_range(keys)
    shape = hi - lo + 1 + 2 * border
    k = keys - (lo - border)
    return (k[:, 0] * shape[1] + k[:, 1]) * shape[2] + k[:, 2], shape


def voxel_downsample(points: NDArray[np.floating], voxel: float) -> Cloud:
    """One point (the first seen) per voxel, in the input's order: even density for clustering
    and grasping."""
    p = np.asarray(points, dtype=float)
    if len(p) == 0:
        return p.astype(np.float32).reshape(0, 3)
    flat, span = _cell_index(np.floor(p / voxel).astype(np.int64))  # one integer per voxel
    if span.prod() <= 32 * len(p) + 4096:  # a dense table of voxels is cheaper than sorting
        first = np.full(int(span.prod()), len(p), dtype=np.int64)
        np.minimum.at(first, flat, np.arange(len(p)))
        keep = first[flat] == np.arange(len(p))
        return p.compress(keep, axis=0).astype(np.float32)
    _, idx = np.unique(flat, return_index=True)
    return p.take(np.sort(idx), axis=0).astype(np.float32)


def remove_outliers(points: Cloud, radius: float = 0.012, min_neighbours: int = 3) -> Cloud:
    """Radius outlier removal (as PCL's filter of that name): drop points with fewer than
    ``min_neighbours`` others within ``radius``. Sensor noise flings single points off edges,
    which would inflate the bounding box; a sparse but real row of points (a top face seen at a
    grazing angle) keeps its neighbours along the row and stays.

    Exact, but fast: on a grid of cells ``radius / 3`` wide, any two points in a cell and its 18
    face- and edge-neighbours are at most ``radius`` apart, so a point with enough points there
    is kept without a search; only the others (edge points, usually a few percent) are counted
    exactly, against all points when they are few, else with a k-d tree.
    """
    if len(points) <= min_neighbours:
        return points
    from scipy.spatial import cKDTree

    p = np.asarray(points, dtype=np.float64)
    # A free cell on every side: neighbour lookups stay inside the grid.
    flat, (n0, n1, n2) = _cell_index(np.floor(p / (radius / 3)).astype(np.int64), border=1)
    grid = np.bincount(flat, minlength=n0 * n1 * n2)
    near = np.zeros(len(p), dtype=np.int64)
    for i, j, k in _NEIGHBOURS_18:
        near += grid[flat + ((i * n1 + j) * n2 + k)]
    keep = near - 1 >= min_neighbours  # minus the point itself
    unsure = np.flatnonzero(~keep)
    if 0 < len(unsure) * len(p) <= 200_000:  # usually a handful: count them against all points
        q = p[unsure]
        pp = np.einsum("ij,ij->i", p, p)
        d2 = pp[unsure][:, None] + pp[None, :] - 2.0 * (q @ p.T)
        keep[unsure] = (d2 <= radius * radius).sum(axis=1) - 1 >= min_neighbours
    elif len(unsure):
        tree = cKDTree(p, balanced_tree=False, compact_nodes=False)  # built for one query
        dist, _ = tree.query(p[unsure], k=min_neighbours + 1, distance_upper_bound=radius)
        keep[unsure] = np.isfinite(dist[:, -1])  # the point itself is its own nearest
    return points.compress(keep, axis=0)


_NEIGHBOURS_18 = [
    (i, j, k)
    for i in (-1, 0, 1)
    for j in (-1, 0, 1)
    for k in (-1, 0, 1)
    if abs(i) + abs(j) + abs(k) <= 2
]
"""A cell and its face and edge neighbours: two points in them differ by at most (2, 2, 1) cells
along the axes in some order, that is by at most 3 cell widths."""


def cluster(points: Cloud, cfg: PerceptionConfig, seed: int = 0) -> list[Cloud]:
    """k-means clusters of the cropped cloud (paper Sec. III-C), largest first.

    k is the number of spatially separate groups of points (connected components of an
    occupancy grid of ``cluster_cell``, 1.5 cm, at most ``n_clusters_max``); k-means, started
    from those groups' centroids, then assigns the points. With one object on the shelf, as in
    the paper, k is 1.
    """
    from scipy import ndimage

    if len(points) < cfg.min_cluster_points:
        return []
    cell = cfg.cluster_cell
    flat, shape = _cell_index(np.floor((points - _col_range(points)[0]) / cell).astype(np.int64))
    grid = np.zeros(int(shape.prod()), dtype=bool)
    grid[flat] = True
    labels, n = ndimage.label(grid.reshape(tuple(shape)), structure=_CUBE_3)
    point_labels = labels.ravel().take(flat) - 1
    sizes = np.bincount(point_labels, minlength=n)
    groups = [i for i in np.argsort(-sizes) if sizes[i] >= cfg.min_cluster_points]
    groups = groups[: cfg.n_clusters_max]
    if len(groups) <= 1:
        parts = [points.compress(point_labels == groups[0], axis=0)] if groups else []
    else:  # scikit-learn only here: importing it costs every start-up about a second
        from sklearn.cluster import KMeans

        init = np.stack([points[point_labels == g].mean(axis=0) for g in groups])
        km = KMeans(n_clusters=len(groups), init=init, n_init=1, random_state=seed % 2**32)
        km.fit(points)
        parts = [points.compress(km.labels_ == i, axis=0) for i in range(len(groups))]
    parts = [c for c in parts if len(c) >= cfg.min_cluster_points]
    return sorted(parts, key=len, reverse=True)


_CUBE_3 = np.ones((3, 3, 3), dtype=bool)
"""Full 26-connectivity for ``ndimage.label``."""


def foreground_threshold(
    background: NDArray[np.floating], cam: CameraConfig, k: float = 3.0
) -> NDArray[np.float32]:
    """The depth a pixel must be nearer than to stand in front of the known shelf: ``k`` sigma of
    the sensor noise and 2 mm in front of the empty shelf's depth (``background``, metric).

    The robot knows the shelf's model and where it is (paper Sec. III-C); its expected depth image
    removes the shelf's surfaces far more reliably than a crop margin can under Kinect noise,
    while a 1.5 cm book still stands out.
    """
    bg = np.asarray(background, dtype=np.float32)
    return (bg - k * depth_sigma(bg, cam) - 0.002).astype(np.float32)


def median_denoise(
    depth: NDArray[np.floating], threshold: NDArray[np.floating]
) -> NDArray[np.float32]:
    """3 x 3 median filter of the depth image where something stands in front of the shelf, as
    depth drivers and point-cloud pipelines do: it cuts the axial noise about 2.4 times and keeps
    edges, so bounding boxes are not smeared outwards by noise.

    Only pixels with a foreground pixel in their 3 x 3 window are filtered: anywhere else the
    median of background is background, and leaving the shelf's own depth steps unfiltered keeps
    them from turning into false foreground.
    """
    z = np.asarray(depth, dtype=np.float32)
    flat = np.flatnonzero(grow(z < threshold))  # flat indices: faster than 2-D ones in numpy
    if len(flat) == 0:
        return z
    padded = _pad_edge(z).ravel()  # the border as scipy's mode="nearest"
    w = z.shape[1] + 2
    base = flat + 2 * (flat // z.shape[1])  # the top-left neighbour in the padded image
    v = [padded.take(base + (dr * w + dc)) for dr in range(3) for dc in range(3)]
    for a, b in _MEDIAN9:  # a sorting network: v[4] ends as the median of the nine
        v[a], v[b] = np.minimum(v[a], v[b]), np.maximum(v[a], v[b])
    out = z.copy()
    out.ravel()[flat] = v[4]
    return out


def _pad_edge(z: NDArray[np.float32]) -> NDArray[np.float32]:
    """``np.pad(z, 1, mode="edge")`` of a 2-D image, without np.pad's per-call overhead."""
    h, w = z.shape
    out = np.empty((h + 2, w + 2), dtype=z.dtype)
    out[1:-1, 1:-1] = z
    out[0, 1:-1], out[-1, 1:-1] = z[0], z[-1]
    out[:, 0], out[:, -1] = out[:, 1], out[:, -2]
    return out


_MEDIAN9 = [
    (1, 2), (4, 5), (7, 8), (0, 1), (3, 4), (6, 7), (1, 2), (4, 5), (7, 8), (0, 3),
    (5, 8), (4, 7), (3, 6), (1, 4), (2, 5), (4, 7), (4, 2), (6, 4), (4, 2),
]  # fmt: skip
"""Compare-exchange pairs of the 19-step median-of-9 network (Paeth, Graphics Gems, 1990)."""


def grow(mask: NDArray[np.bool_], steps: int = 1) -> NDArray[np.bool_]:
    """Binary dilation of an image mask by a (2 steps + 1)-pixel square."""
    out = np.asarray(mask, dtype=bool)
    for _ in range(steps):
        rows = out.copy()
        rows[1:] |= out[:-1]
        rows[:-1] |= out[1:]
        out = rows.copy()
        out[:, 1:] |= rows[:, :-1]
        out[:, :-1] |= rows[:, 1:]
    return out


class Perceiver:
    """The pipeline for one camera looking at one shelf: what depends only on the empty shelf
    (its depth in the cell's window and the foreground threshold) is computed once."""

    def __init__(
        self,
        camera: CameraModel,
        cam_cfg: CameraConfig,
        shelf: ShelfConfig,
        cfg: PerceptionConfig,
        background_window: NDArray[np.floating],
        roi: tuple[int, int, int, int],
    ) -> None:
        """``background_window``: the empty shelf's depth buffer in the window ``roi``."""
        self.camera, self.cam_cfg, self.shelf, self.cfg = camera, cam_cfg, shelf, cfg
        self.roi = roi
        r0, r1, c0, c1 = roi
        bg_window = np.asarray(background_window, dtype=np.float32)
        if bg_window.shape != (r1 - r0, c1 - c0):
            raise ValueError(f"background window {bg_window.shape} does not match roi {roi}")
        self.background_window = bg_window
        self._in_front = bg_window - np.float32(1e-6)  # a buffer value below this is not shelf
        self.background_depth = camera.depth_from_buffer(bg_window).astype(np.float32)
        self.threshold = foreground_threshold(self.background_depth, cam_cfg)

    @functools.cached_property
    def _rays(self) -> tuple[NDArray[np.float64], list[NDArray[np.float64]]]:
        """The camera's position and, per window pixel (flat, row-major), the x, y and z of the
        step from it to the pixel's point at unit depth: a pixel's point at depth ``z`` is
        ``eye + z * ray``, the unprojection of :meth:`CameraModel.unproject_pixels` in one
        multiply-add a coordinate."""
        r0, r1, c0, c1 = self.roi
        cam = self.camera
        rows, cols = np.mgrid[r0:r1, c0:c1]
        eye = np.asarray(np.linalg.inv(cam.view)[:3, 3], dtype=np.float64)
        unit = cam.unproject_pixels(
            cols.ravel(), rows.ravel(), cam.buffer_from_depth(np.ones(rows.size))
        )
        return eye, [np.ascontiguousarray(unit[:, i] - eye[i]) for i in range(3)]

    def points(self, depth: NDArray[np.float32], fg: NDArray[np.bool_], a0: int, b0: int) -> Cloud:
        """The ``fg`` pixels of a depth image (metric; its top-left pixel at row ``a0``, column
        ``b0`` of the window) as points in the shelf frame, cropped to the cell."""
        eye, rays = self._rays
        sub = np.flatnonzero(fg)
        rows, cols = np.divmod(sub, fg.shape[1])
        flat = (rows + a0) * (self.roi[3] - self.roi[2]) + (cols + b0)
        z = np.ascontiguousarray(depth).ravel().take(sub).astype(np.float64)
        x, y, h = (rays[i].take(flat) * z + eye[i] for i in range(3))
        ok = _in_cell(x, y, h, self.shelf, self.cfg.crop_margin)
        return np.column_stack([x.compress(ok), y.compress(ok), h.compress(ok)]).astype(np.float32)

    def add_noise(
        self, depth: NDArray[np.float32], seen: NDArray[np.bool_], rng: np.random.Generator
    ) -> NDArray[np.float32]:
        """Kinect-like noise on the pixels where anything stands in front of the empty shelf
        (``seen``) and on two pixels around them; the others keep the shelf's exact depth.

        Everything downstream sees the same as with noise on every pixel: a pixel of bare shelf
        crosses the foreground threshold (3 sigma + 2 mm) with a probability of about 3e-5, a
        few pixels a frame, and the median filter would remove each of them, since a lone
        pixel's median is the background; the median of a pixel near the object reads noisy
        values only, as its 3 x 3 window lies in the noisy zone. Drawing the noise where it can
        matter costs a tenth of drawing it everywhere.
        """
        zone = np.flatnonzero(grow(seen, steps=2))
        out = np.array(depth, dtype=np.float32)  # a contiguous copy, so ravel() is a view
        noisy = add_depth_noise(out.ravel().take(zone), self.cam_cfg, rng)
        out.ravel()[zone] = np.clip(noisy, self.camera.near, self.camera.far)
        return out

    def frame(
        self, zbuf: NDArray[np.floating], rng: np.random.Generator | None = None, seed: int = 0
    ) -> Perception:
        """Perceive a whole camera frame (OpenGL depth buffer in [0, 1], (H, W))."""
        r0, r1, c0, c1 = self.roi
        return self.window(np.asarray(zbuf)[r0:r1, c0:c1], rng, seed)

    def window(
        self,
        zbuf: NDArray[np.floating],
        rng: np.random.Generator | None = None,
        seed: int = 0,
        *,
        box: tuple[int, int, int, int] | None = None,
    ) -> Perception:
        """Perceive the cell's window of a frame (the rows and columns of ``roi``).

        With ``rng`` given, Kinect-like axial noise is added to the depth first (the simulator's
        depth is noise-free) and then median-filtered as a depth driver would. ``box`` (rows
        a0:a1, columns b0:b1 of the window), when given, promises that the window is the empty
        shelf outside it, so only the box is searched for what stands in front.
        """
        cam = self.camera
        zb = np.asarray(zbuf, dtype=np.float32)
        h, w = zb.shape
        s0, s1, t0, t1 = box if box is not None else (0, h, 0, w)
        seen = np.zeros((h, w), dtype=bool)
        seen[s0:s1, t0:t1] = zb[s0:s1, t0:t1] < self._in_front[s0:s1, t0:t1]
        inside = seen[s0:s1, t0:t1]
        rr, cc = np.flatnonzero(inside.any(axis=1)), np.flatnonzero(inside.any(axis=0))
        if len(rr) == 0:
            return Perception(np.zeros((0, 3), np.float32), None, "no object seen in the cell", 0)
        # Only the box around what is seen can hold foreground: the noise zone (2 pixels) and
        # the median's windows (1 more) lie inside it.
        a0, a1 = max(s0 + int(rr[0]) - 4, 0), min(s0 + int(rr[-1]) + 5, h)
        b0, b1 = max(t0 + int(cc[0]) - 4, 0), min(t0 + int(cc[-1]) + 5, w)
        depth = cam.depth_from_buffer(zb[a0:a1, b0:b1]).astype(np.float32)
        thr = self.threshold[a0:a1, b0:b1]
        if rng is not None:
            depth = median_denoise(self.add_noise(depth, seen[a0:a1, b0:b1], rng), thr)
        down = voxel_downsample(self.points(depth, depth < thr, a0, b0), self.cfg.voxel)
        clusters = cluster(down, self.cfg, seed=seed)
        if not clusters:
            return Perception(np.zeros((0, 3), np.float32), None, "no object seen in the cell", 0)
        # One object (paper Sec. III-C): the largest cluster.
        c = self.cfg
        target = remove_outliers(clusters[0], c.outlier_radius, c.outlier_min_neighbours)
        if len(target) < 3:  # e.g. an outlier radius below the voxel: no point has neighbours
            return Perception(
                np.zeros((0, 3), np.float32),
                None,
                f"no object seen in the cell: {len(target)} of the largest cluster's "
                f"{len(clusters[0])} points kept by the outlier removal (radius "
                f"{c.outlier_radius * 1000:g} mm, {c.outlier_min_neighbours} neighbours)",
                len(clusters),
            )
        state = fit_box(target)
        hidden = hidden_faces(
            target,
            state,
            self._rays[0],
            self.shelf,
            band=c.face_band,
            edge=c.sight_edge,
            share=c.hidden_share,
        )
        return Perception(target, state, "", len(clusters), hidden)


@dataclass(frozen=True)
class Perception:
    """Result of perceiving the cell: target cloud and its state, or why there is none."""

    cloud: Cloud
    state: ObjectState | None
    reason: str = ""
    n_clusters: int = 0
    hidden: tuple[str, ...] = ()
    """The faces of the box the camera could not see (:func:`hidden_faces`): its extent there is
    a lower bound, so a trial with any is kept out of training."""


def perceive(
    zbuf: NDArray[np.floating],
    background: NDArray[np.floating],
    camera: CameraModel,
    cam_cfg: CameraConfig,
    shelf: ShelfConfig,
    cfg: PerceptionConfig,
    *,
    rng: np.random.Generator | None = None,
    seed: int = 0,
    roi: tuple[int, int, int, int] | None = None,
) -> Perception:
    """The whole pipeline from a depth frame and the known empty-shelf frame (both OpenGL depth
    buffers in [0, 1]); a :class:`Perceiver` does the same for many frames of one camera."""
    r0, r1, c0, c1 = roi if roi is not None else cell_roi(camera, shelf)
    window = np.asarray(background)[r0:r1, c0:c1]
    return Perceiver(camera, cam_cfg, shelf, cfg, window, (r0, r1, c0, c1)).frame(zbuf, rng, seed)
