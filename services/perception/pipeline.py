"""The perception pipeline as pure functions (no Zenoh): depth image -> point cloud -> objects.

Sec. 3.4.1 (and 3.4.3, Fig. 3.25): the head camera's depth image is back-projected into the base
frame, cut to a known region (pass-through filter), the support plane (table, or the box's floor) is
found by RANSAC and removed, and the points left are clustered by DBSCAN; a cluster too large for one
object is cut in two where it is lowest (:func:`cut_merged`).  Each cluster is described
(centre, principal axes, extent, top) and given approach vectors by the *simple grasp generator*:
top approaches at the top centre of the cluster, hand z down, hand x along the cluster's horizontal
minor axis (the fingers close across its narrow side), and the same turned 90 deg about z; when touching
objects merged into one cluster put that centre over a lower object or between them, over the top of
the highest of them instead (:func:`grasp_point`).  Sec. 3.4.2:
the cap of a held bottle is the top part of the cluster near a given point; its centroid is the cap
centre, approached from the top.

Everything here works in the robot base frame, metres.  Nothing here reads ground truth.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import open3d as o3d

from common.geometry import down_rotation, quat_to_rot, rot_to_quat
from common.messages import CameraSnapshot, ObjectCluster

#: RANSAC inlier distance of the support plane, m.
PLANE_DIST_M = 0.004
#: Points less than this above the plane are removed with it (edges, the plane's own noise), m.
PLANE_CLEARANCE_M = 0.006
#: A support plane's normal is within this angle of the base z, rad.
PLANE_MAX_TILT_RAD = math.radians(15.0)
PLANE_RANSAC_N = 3
PLANE_ITERATIONS = 500
#: Planes tried before giving up on finding a horizontal one.
PLANE_ATTEMPTS = 3
#: Voxel size of the downsampled cloud the clustering runs on, m (0: no downsampling).
VOXEL_M = 0.003
#: DBSCAN neighbourhood radius, m, and its core-point count.
DBSCAN_EPS_M = 0.009
DBSCAN_MIN_POINTS = 6
#: Heights are scaled by this before clustering: the camera looks down steeply, so the gaps that
#: occlusion opens between the visible parts of one object (a head over a body) are mostly vertical.
DBSCAN_Z_SCALE = 0.25
#: Clusters of fewer (downsampled) points are dropped as noise.
MIN_CLUSTER_POINTS = 40
#: Percentiles of the points taken as a cluster's ends along an axis (DBSCAN already drops stray
#: points; raise the lower one above 0 for a noisy sensor).
EXTENT_PERCENTILES = (0.0, 100.0)
#: The cap is the part of the bottle's cluster this far below its highest point, m.
CAP_DEPTH_M = 0.015
#: Fewest points of a cap.
MIN_CAP_POINTS = 10
#: The top part of a cluster is its points this far below its highest point, m: the top of the
#: highest object when touching objects merge into one cluster (Sec. 3.4.3: objects in a box).
TOP_PART_DEPTH_M = 0.02
#: Fewest points of a top part.
MIN_TOP_POINTS = 10
#: A top part whose footprint centre is farther than this from the cluster's is taken as the top of
#: one of several merged objects, and the approaches go over it, m (measured on the empty_box scenes:
#: an isolated object's top part is within 2.2 cm of its footprint centre, a rubber duck's head the
#: farthest; merged objects' 2.6 cm and more).
TOP_PART_OFFSET_M = 0.025
#: The cluster "under" its footprint centre: its points within this of it in x, y, m.
CENTRE_RADIUS_M = 0.01
#: A cluster whose footprint is longer than this, or wider than MAX_OBJECT_WIDTH_M, is touching objects and
#: is cut in two, m: the scenarios' longest objects lie within 12 cm (the toy hammer, the stapler), the
#: widest within 10 cm (a 10 cm ring was seen up to 1 cm wider); merged pairs in the box measured
#: 14.5 x 12.3 to 19 x 10 cm (Dec. 2026), and grasps at their middle, between the objects, met nothing
#: (5 times in a run).
MAX_OBJECT_LENGTH_M = 0.15
MAX_OBJECT_WIDTH_M = 0.115
#: The cut goes across the footprint's major axis, between these fractions of its length, where the
#: cluster's highest point within CUT_BAND_M of it is lowest (the gap, or the fold, between two objects);
#: cuts tried every CUT_STEP_M, m.
CUT_RANGE = (0.3, 0.7)
CUT_BAND_M = 0.005
CUT_STEP_M = 0.005
#: Cuts of one cluster at most (the box's five objects all touching): with 2, four touching objects (seed 0:
#: sponge, tennis ball, toy hammer, duck) came out in three parts, one of them the ball and the sponge 20 cm
#: long, whose grasp at its middle came down between them (Dec. 2026).
MAX_CUTS = 4


class PerceptionError(ValueError):
    """A request perception cannot answer; the message names the field or the stage and the value."""


# ------------------------------------------------------------------ input checks


def check_bounds(bounds_min: Sequence[float], bounds_max: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """Validate a pass-through box.

    Args:
        bounds_min, bounds_max: (3,) m, base frame.

    Returns:
        The two as (3,) float arrays.

    Raises:
        PerceptionError: a wrong length, a non-finite value or ``bounds_min[i] > bounds_max[i]``, named.
    """
    out = []
    for name, value in (("bounds_min", bounds_min), ("bounds_max", bounds_max)):
        arr = np.asarray(value, dtype=float).ravel()
        if arr.shape != (3,):
            raise PerceptionError(f"{name} must have 3 values (x, y, z in m), got {len(arr)}: {list(value)}")
        if not np.all(np.isfinite(arr)):
            raise PerceptionError(f"{name} must be finite, got {arr.tolist()}")
        out.append(arr)
    lo, hi = out
    for i, axis in enumerate("xyz"):
        if lo[i] > hi[i]:
            raise PerceptionError(f"bounds_min.{axis} = {lo[i]} m is above bounds_max.{axis} = {hi[i]} m")
    return lo, hi


def check_point(value: Sequence[float], name: str) -> np.ndarray:
    """A finite (3,) point, or :class:`PerceptionError` naming ``name`` and the value."""
    arr = np.asarray(value, dtype=float).ravel()
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise PerceptionError(f"{name} must be 3 finite values (x, y, z in m), got {list(value)}")
    return arr


# ------------------------------------------------------------------ point cloud


def depth_image(snap: CameraSnapshot) -> np.ndarray:
    """The (height, width) float32 depth of a snapshot, m.

    Raises:
        PerceptionError: the snapshot has no depth, or depth of the wrong size.
    """
    n = snap.width * snap.height
    if len(snap.depth) != 4 * n:
        raise PerceptionError(f"snapshot depth has {len(snap.depth)} bytes, expected {4 * n} "
                              f"({snap.width} x {snap.height} float32)")
    return np.frombuffer(snap.depth, dtype=np.float32).reshape(snap.height, snap.width)


def rgb_image(snap: CameraSnapshot) -> np.ndarray | None:
    """The (height, width, 3) uint8 RGB of a snapshot, or None when it has none."""
    if len(snap.rgb) != 3 * snap.width * snap.height:
        return None
    return np.frombuffer(snap.rgb, dtype=np.uint8).reshape(snap.height, snap.width, 3)


def back_project(depth: np.ndarray, fx: float, fy: float, cx: float, cy: float,
                 pose: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """Points of a depth image in the base frame.

    Args:
        depth: (H, W) m along the optical axis; 0 or non-finite: no return (skipped).
        fx, fy, cx, cy: pinhole intrinsics, px (OpenCV pixel-index convention).
        pose: (7,) the optical frame (x right, y down, z forward) in the base frame.

    Returns:
        (points (N, 3) m base frame, pixels (N,) flat row-major indices of the pixels they come from).
    """
    d = np.asarray(depth, dtype=np.float64)
    flat = d.ravel()
    pixels = np.flatnonzero(np.isfinite(flat) & (flat > 0))
    z = flat[pixels]
    v, u = np.divmod(pixels, d.shape[1])
    local = np.column_stack([(u - cx) / fx * z, (v - cy) / fy * z, z])
    pos, rot = np.asarray(pose[:3], dtype=float), quat_to_rot(pose[3:])
    return local @ rot.T + pos, pixels


def snapshot_cloud(snap: CameraSnapshot) -> tuple[np.ndarray, np.ndarray]:
    """:func:`back_project` of a snapshot's own depth, intrinsics and pose."""
    return back_project(depth_image(snap), snap.fx, snap.fy, snap.cx, snap.cy, snap.pose)


def project(points: np.ndarray, snap: CameraSnapshot) -> np.ndarray:
    """Pixel coordinates of base-frame points in a snapshot.

    Args:
        points: (N, 3) m, base frame.

    Returns:
        (N, 2) float (u, v) px; points behind the camera get NaN.
    """
    pos, rot = np.asarray(snap.pose[:3], dtype=float), quat_to_rot(snap.pose[3:])
    local = (np.atleast_2d(points) - pos) @ rot
    z = local[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.column_stack([snap.fx * local[:, 0] / z + snap.cx, snap.fy * local[:, 1] / z + snap.cy])
    uv[z <= 0] = np.nan
    return uv


def crop(points: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Mask (N,) bool of the points inside the closed box ``lo``..``hi`` (the pass-through filter)."""
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    return (x >= lo[0]) & (x <= hi[0]) & (y >= lo[1]) & (y <= hi[1]) & (z >= lo[2]) & (z <= hi[2])


def _pcd(points: np.ndarray) -> o3d.geometry.PointCloud:
    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(points, dtype=np.float64)))


def voxel_indices(points: np.ndarray, voxel_m: float = VOXEL_M) -> np.ndarray:
    """Indices of one point per occupied voxel (the first of each), for a lighter cloud.

    Args:
        points: (N, 3) m.
        voxel_m: voxel edge, m; 0 keeps every point.

    Returns:
        (M,) sorted indices into ``points``.
    """
    if voxel_m <= 0 or len(points) == 0:
        return np.arange(len(points))
    cells = np.floor(points / voxel_m).astype(np.int64)
    cells -= cells.min(axis=0)
    span = cells.max(axis=0) + 1
    key = (cells[:, 0] * span[1] + cells[:, 1]) * span[2] + cells[:, 2]  # one int64 per voxel
    _, first = np.unique(key, return_index=True)
    return np.sort(first)


# ------------------------------------------------------------------ support plane


def fit_support_plane(points: np.ndarray, seed: int = 0, dist_m: float = PLANE_DIST_M,
                      iterations: int = PLANE_ITERATIONS) -> np.ndarray:
    """The support plane by RANSAC (Open3D ``segment_plane``): the largest near-horizontal plane.

    A plane tilted more than ``PLANE_MAX_TILT_RAD`` (a wall, a large object face) is set aside and the
    search repeated on the rest, up to ``PLANE_ATTEMPTS`` times.

    Args:
        points: (N, 3) m, base frame.
        seed: seed of Open3D's random generator (the same cloud and seed give the same plane).

    Returns:
        (4,) a b c d with (a, b, c) a unit normal pointing up (c > 0): a x + b y + c z + d = 0.

    Raises:
        PerceptionError: too few points, or no horizontal plane.
    """
    if len(points) < max(PLANE_RANSAC_N, 10):
        raise PerceptionError(f"support plane: {len(points)} points inside the bounds, too few for a plane")
    o3d.utility.random.seed(int(seed))
    rest = np.asarray(points, dtype=float)
    for _ in range(PLANE_ATTEMPTS):
        if len(rest) < PLANE_RANSAC_N:
            break
        model, inliers = _pcd(rest).segment_plane(dist_m, PLANE_RANSAC_N, iterations)
        plane = np.asarray(model, dtype=float)
        plane /= np.linalg.norm(plane[:3])
        if plane[2] < 0:
            plane = -plane
        if plane[2] >= math.cos(PLANE_MAX_TILT_RAD):
            return plane
        rest = np.delete(rest, np.asarray(inliers, dtype=int), axis=0)
    raise PerceptionError(f"support plane: no plane within {math.degrees(PLANE_MAX_TILT_RAD):.0f} deg of "
                          f"horizontal among {len(points)} points")


def above_plane(points: np.ndarray, plane: np.ndarray, clearance_m: float = PLANE_CLEARANCE_M) -> np.ndarray:
    """Mask (N,) of the points more than ``clearance_m`` above the plane (the plane and below go)."""
    return points @ plane[:3] + plane[3] > clearance_m


# ------------------------------------------------------------------ clusters


def cluster_labels(points: np.ndarray, eps_m: float = DBSCAN_EPS_M, min_points: int = DBSCAN_MIN_POINTS,
                   min_cluster: int = MIN_CLUSTER_POINTS, z_scale: float = DBSCAN_Z_SCALE) -> np.ndarray:
    """DBSCAN (Open3D ``cluster_dbscan``) labels, small clusters dropped, largest cluster first.

    Args:
        points: (N, 3) m, base frame.
        eps_m: neighbourhood radius, m; min_points: DBSCAN's core count; min_cluster: fewest points kept.
        z_scale: factor on z before clustering (1: plain Euclidean).

    Returns:
        (N,) int: 0, 1, ... the cluster (by decreasing size), -1 noise or a dropped cluster.
    """
    if len(points) == 0:
        return np.zeros(0, dtype=int)
    scaled = points * np.array([1.0, 1.0, z_scale])
    raw = np.asarray(_pcd(scaled).cluster_dbscan(eps_m, min_points, print_progress=False), dtype=int)
    ids, counts = np.unique(raw[raw >= 0], return_counts=True)
    keep = [i for c, i in sorted(zip(-counts, ids, strict=True)) if -c >= min_cluster]
    labels = np.full(len(points), -1, dtype=int)
    for new, old in enumerate(keep):
        labels[raw == old] = new
    return labels


def cut_merged(points: np.ndarray, cuts: int = MAX_CUTS) -> list[np.ndarray]:
    """A cluster too large for one object (:data:`MAX_OBJECT_LENGTH_M`, :data:`MAX_OBJECT_WIDTH_M`) cut
    across its footprint's major axis where it is lowest (:data:`CUT_RANGE`), each part again while too
    large, up to ``cuts`` cuts in all.

    Args:
        points: (N, 3) m, base frame, one cluster.

    Returns:
        Index arrays into ``points``, one per part (the whole when it is not cut, or a part would have fewer
        than MIN_CLUSTER_POINTS points).
    """
    whole = np.arange(len(points))
    if cuts <= 0 or len(points) < 2 * MIN_CLUSTER_POINTS:
        return [whole]
    centre, major, _, width = horizontal_frame(points)
    if width[0] <= MAX_OBJECT_LENGTH_M and width[1] <= MAX_OBJECT_WIDTH_M:
        return [whole]
    along = (points[:, :2] - centre) @ major
    lo = float(along.min())
    length = float(along.max()) - lo
    tried = np.arange(lo + CUT_RANGE[0] * length, lo + CUT_RANGE[1] * length, CUT_STEP_M)
    if not len(tried):
        return [whole]
    heights = [float(points[np.abs(along - c) <= CUT_BAND_M, 2].max(initial=-np.inf)) for c in tried]
    cut = float(tried[int(np.argmin(heights))])
    parts = [whole[along < cut], whole[along >= cut]]
    if min(len(p) for p in parts) < MIN_CLUSTER_POINTS:
        return [whole]
    first = [parts[0][i] for i in cut_merged(points[parts[0]], cuts - 1)]
    return first + [parts[1][i] for i in cut_merged(points[parts[1]], cuts - len(first))]


def cut_labels(points: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """:func:`cluster_labels`' labels with every cluster :func:`cut_merged`, renumbered largest first."""
    parts = []
    for i in range(int(labels.max(initial=-1)) + 1):
        members = np.flatnonzero(labels == i)
        parts += [members[p] for p in cut_merged(points[members])]
    out = np.full(len(points), -1, dtype=int)
    for new, members in enumerate(sorted(parts, key=len, reverse=True)):
        out[members] = new
    return out


def principal_axes(points: np.ndarray) -> np.ndarray:
    """PCA of a point set: (3, 3) rotation whose columns are the eigenvectors, major first, right-handed.

    Each axis's sign is chosen deterministically (its largest component positive, then the third
    column made ``x cross y``).
    """
    centred = points - points.mean(axis=0)
    cov = centred.T @ centred / max(len(points) - 1, 1)
    _, vecs = np.linalg.eigh(cov)
    axes = vecs[:, ::-1].copy()
    for i in range(2):
        if axes[np.argmax(np.abs(axes[:, i])), i] < 0:
            axes[:, i] = -axes[:, i]
    axes[:, 2] = np.cross(axes[:, 0], axes[:, 1])
    return axes


def horizontal_frame(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The footprint of a point set in the base xy plane.

    Returns:
        (centre (2,) m: the middle of the footprint's extent along its principal axes, major (2,) and
        minor (2,) unit axes of the footprint, width (2,) m along major and minor).  The middle of the
        extent, unlike the mean, is not pulled towards the camera by the visible side faces.
    """
    xy = points[:, :2]
    mean = xy.mean(axis=0)
    cov = np.cov((xy - mean).T) if len(xy) > 2 else np.eye(2)
    _, vecs = np.linalg.eigh(cov)
    major, minor = vecs[:, 1], vecs[:, 0]
    if major[np.argmax(np.abs(major))] < 0:
        major = -major
    minor = np.array([-major[1], major[0]])
    local = (xy - mean) @ np.column_stack([major, minor])
    lo, hi = np.percentile(local, EXTENT_PERCENTILES, axis=0)
    centre = mean + np.column_stack([major, minor]) @ ((lo + hi) / 2)
    return centre, major, minor, hi - lo


def top_approaches(top: np.ndarray, minor_xy: np.ndarray) -> tuple[tuple[float, ...], ...]:
    """The simple grasp generator's top approaches at ``top``.

    Args:
        top: (3,) m, the point the hand approaches (the top centre of the object).
        minor_xy: (2,) the object's horizontal minor axis (the fingers close along it).

    Returns:
        Two poses (7,) x y z qw qx qy qz: hand z down, hand x along the minor axis; and the same turned
        90 deg about z (hand x along the major axis).
    """
    yaw = math.atan2(minor_xy[1], minor_xy[0])
    # hand x and -x close the same fingers: keep the yaw in (-90, 90] deg, the wrist turns less
    if yaw > math.pi / 2:
        yaw -= math.pi
    elif yaw <= -math.pi / 2:
        yaw += math.pi
    poses = []
    for y in (yaw, yaw + math.pi / 2 if yaw <= 0 else yaw - math.pi / 2):
        q = rot_to_quat(down_rotation(y))
        poses.append(tuple(float(v) for v in (*top, *q)))
    return tuple(poses)


def top_part(points: np.ndarray, depth_m: float = TOP_PART_DEPTH_M) -> np.ndarray:
    """The top of the highest object in a cluster: the cluster's points within ``depth_m`` of its
    highest point, clustered again (DBSCAN, as :func:`find_cap` does), the part holding the highest.

    Touching objects come out of :func:`cluster_labels` as one cluster whose footprint centre may lie
    between them, over nothing; the top of the highest of them is one object's.

    Args:
        points: (N, 3) m, base frame, one cluster.

    Returns:
        (k, 3) the top part's points; all of ``points`` when too few make a top part.
    """
    top = points[points[:, 2] >= points[:, 2].max() - depth_m]
    if len(top) < MIN_TOP_POINTS:
        return points
    labels = cluster_labels(top, min_cluster=MIN_TOP_POINTS)
    if labels.max() < 0:
        return points
    top_label = labels[np.argmax(np.where(labels >= 0, top[:, 2], -np.inf))]
    return top[labels == top_label]


def grasp_point(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where the simple grasp generator approaches a cluster, and the axis its fingers close along.

    The top centre (footprint centre, ``top_z``) and the footprint's minor axis; but when the cluster
    under that centre (within ``CENTRE_RADIUS_M``) is lower than its top part, or absent, and the
    :func:`top_part` is off the centre by more than ``TOP_PART_OFFSET_M`` (touching objects merged into
    one cluster: the centre is over a lower one, or between them), the top part's own footprint centre
    and minor axis, at ``top_z``.

    Returns:
        (point (3,) m, minor axis (2,) unit).
    """
    centre_xy, _, minor, _ = horizontal_frame(points)
    top_z = float(points[:, 2].max())
    under = points[np.linalg.norm(points[:, :2] - centre_xy, axis=1) <= CENTRE_RADIUS_M]
    if len(under) and float(under[:, 2].max()) >= top_z - TOP_PART_DEPTH_M:
        return np.array([centre_xy[0], centre_xy[1], top_z]), minor  # the centre is on the top: one object
    part = top_part(points)
    if len(part) < len(points) and len(part) >= 3:
        part_xy, _, part_minor, _ = horizontal_frame(part)
        if float(np.linalg.norm(part_xy - centre_xy)) > TOP_PART_OFFSET_M:
            return np.array([part_xy[0], part_xy[1], top_z]), part_minor
    return np.array([centre_xy[0], centre_xy[1], top_z]), minor


def describe(points: np.ndarray) -> ObjectCluster:
    """Summary and top approaches of one cluster.

    Args:
        points: (N, 3) m, base frame, N >= 3.

    Returns:
        The cluster: ``centroid`` the centre of its horizontal footprint (x, y) and the middle of its
        height (z); ``axes`` its PCA (row-major 3x3, columns the eigenvectors); ``extent`` along them
        (0.5 to 99.5 percentile); ``top_z``; two top approaches at its :func:`grasp_point` (the top
        centre, or the top of the highest of several merged objects).
    """
    axes = principal_axes(points)
    local = (points - points.mean(axis=0)) @ axes
    lo, hi = np.percentile(local, EXTENT_PERCENTILES, axis=0)
    centre_xy, _, _, _ = horizontal_frame(points)
    top_z = float(points[:, 2].max())
    bottom_z = float(np.percentile(points[:, 2], EXTENT_PERCENTILES[0]))
    centroid = (float(centre_xy[0]), float(centre_xy[1]), (top_z + bottom_z) / 2)
    point, minor = grasp_point(points)
    return ObjectCluster(centroid=centroid, axes=tuple(axes.ravel().tolist()),
                         extent=tuple((hi - lo).tolist()), top_z=top_z, n_points=int(len(points)),
                         approaches=top_approaches(point, minor))


# ------------------------------------------------------------------ whole pipeline


@dataclass(frozen=True)
class Segmentation:
    """What :func:`segment` found.

    Attributes:
        points: (M, 3) m, the downsampled points above the support plane, inside the bounds.
        pixels: (M,) flat pixel index of each of them.
        labels: (M,) cluster of each (-1: noise), 0 the largest.
        plane: (4,) the support plane removed.
        n_inside: points inside the bounds (before downsampling and the plane's removal).
    """
    points: np.ndarray
    pixels: np.ndarray
    labels: np.ndarray
    plane: np.ndarray
    n_inside: int

    @property
    def n_clusters(self) -> int:
        return int(self.labels.max() + 1) if len(self.labels) else 0

    def cluster(self, i: int) -> np.ndarray:
        """(n, 3) points of cluster ``i``."""
        return self.points[self.labels == i]


def segment(points: np.ndarray, pixels: np.ndarray, bounds_min: Sequence[float], bounds_max: Sequence[float],
            seed: int = 0) -> Segmentation:
    """Pass-through filter, support-plane removal and clustering of a base-frame cloud.

    Args:
        points: (N, 3) m, base frame; pixels: (N,) their pixel indices (carried along).
        bounds_min, bounds_max: (3,) m, the region to look in.
        seed: RANSAC seed.

    Raises:
        PerceptionError: bad bounds, no points inside them, or no support plane.
    """
    lo, hi = check_bounds(bounds_min, bounds_max)
    inside = crop(points, lo, hi)
    n_inside = int(inside.sum())
    if n_inside == 0:
        raise PerceptionError(f"no depth points inside bounds_min {lo.tolist()} .. bounds_max "
                              f"{hi.tolist()} m (of {len(points)} in the image)")
    pts, pix = points[inside], pixels[inside]
    keep = voxel_indices(pts)
    pts, pix = pts[keep], pix[keep]
    plane = fit_support_plane(pts, seed)
    up = above_plane(pts, plane)
    pts, pix = pts[up], pix[up]
    labels = cut_labels(pts, cluster_labels(pts))
    return Segmentation(points=pts, pixels=pix, labels=labels, plane=plane, n_inside=n_inside)


def detect(points: np.ndarray, pixels: np.ndarray, bounds_min: Sequence[float], bounds_max: Sequence[float],
           seed: int = 0) -> tuple[Segmentation, tuple[ObjectCluster, ...]]:
    """:func:`segment`, then :func:`describe` of every cluster (largest first)."""
    seg = segment(points, pixels, bounds_min, bounds_max, seed)
    return seg, tuple(describe(seg.cluster(i)) for i in range(seg.n_clusters))


@dataclass(frozen=True)
class FoundCap:
    """A cap found in a cloud (:func:`find_cap`).  Lengths in m, base frame."""
    centre: np.ndarray  # (3,) the middle of the cap's footprint and of its height
    approach: tuple[float, ...]  # (7,) x y z qw qx qy qz: the top approach at the cap's top centre
    points: np.ndarray  # (k, 3) the cap's points
    diameter_m: float  # the mean of the footprint's extents along its principal axes


def find_cap(points: np.ndarray, near: Sequence[float], radius_m: float,
             depth_m: float = CAP_DEPTH_M) -> FoundCap:
    """The cap of the bottle whose top is near ``near``: the centroid of the top ``depth_m`` of it.

    The points within ``radius_m`` of ``near`` are clustered (DBSCAN); the cluster holding the highest
    of them is the bottle (or its upper part); its points within ``depth_m`` of its top are the cap.

    Args:
        points: (N, 3) m, base frame (the whole cloud, or the part above the support).
        near: (3,) m, a point near the bottle's top; radius_m: m, how far from it to look.

    Returns:
        The cap: its centre, top approach, points and footprint diameter.

    Raises:
        PerceptionError: a bad ``near`` or ``radius_m``, or too few points to make a cap.
    """
    centre = check_point(near, "near")
    if not (math.isfinite(radius_m) and radius_m > 0):
        raise PerceptionError(f"radius_m must be a positive finite number of m, got {radius_m}")
    local = points[np.linalg.norm(points - centre, axis=1) <= radius_m]
    if len(local) < MIN_CAP_POINTS:
        raise PerceptionError(f"cap: {len(local)} points within radius_m = {radius_m} m of near = "
                              f"{centre.tolist()}, too few")
    labels = cluster_labels(local, min_cluster=MIN_CAP_POINTS)
    if labels.max() < 0:
        raise PerceptionError(f"cap: the {len(local)} points near {centre.tolist()} form no cluster")
    top_label = labels[np.argmax(np.where(labels >= 0, local[:, 2], -np.inf))]
    body = local[labels == top_label]
    cap = body[body[:, 2] >= body[:, 2].max() - depth_m]
    if len(cap) < MIN_CAP_POINTS:
        raise PerceptionError(f"cap: {len(cap)} points in the top {depth_m} m of the object, too few")
    centre_xy, _, minor, width = horizontal_frame(cap)
    top_z = float(cap[:, 2].max())
    cap_centre = np.array([centre_xy[0], centre_xy[1], (top_z + float(cap[:, 2].min())) / 2])
    approach = top_approaches(np.array([centre_xy[0], centre_xy[1], top_z]), minor)[0]
    return FoundCap(centre=cap_centre, approach=approach, points=cap, diameter_m=float(np.mean(width)))
