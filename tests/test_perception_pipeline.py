"""services/perception/pipeline.py on rendered scenes, judged against the truth (which only the test reads).

Scenes are built in-process (a :class:`World` and its head :class:`Camera`, no Zenoh).  The truth of an
object is its own geometry: the centre of its footprint (the middle of the extent of its geoms' hull
points along their horizontal principal axes, the same definition the pipeline uses for the visible
points), its top, and, per pixel, which object a camera ray hits (a ray cast of the same camera).
"""

from __future__ import annotations

import functools
import math

import mujoco
import numpy as np
import pytest

import services.sim  # noqa: F401  (MUJOCO_GL=egl before MuJoCo picks a backend)
from common.geometry import quat_to_rot
from common.messages import CameraSnapshot
from common.scenario import geom_hull, load_scenario
from services.perception import pipeline as P
from services.sim.camera import Camera, optical_pose
from services.sim.world import World

CENTROID_TOL_M = 0.01  # x, y of an isolated object's cluster vs. the truth
TOP_TOL_M = 0.01  # top_z vs. the truth top (the camera sees the top of upright objects)
CAP_TOL_M = 0.01
#: Objects whose geometries come closer than this may merge into one cluster (DBSCAN eps is 9 mm).
MERGE_GAP_M = 0.02
#: An object is "isolated" when every other object is at least this far from it (DBSCAN eps: 9 mm).
ISOLATED_GAP_M = 0.01
#: A cluster "holds" an object when at least this share of its points are on the object.
HOLD_SHARE = 0.1
#: An object is judged only when the camera sees at least this many (downsampled) points of it.
MIN_VISIBLE = 60
BOX_INSET_M = 0.015  # the pass-through box stays this far inside the box walls
BOX_SEEDS = range(10)
TABLE_SEEDS = range(4)


# ------------------------------------------------------------------ scenes and truth


@functools.cache
def scene(name: str, seed: int):
    """World, snapshot and the object hit by each pixel's ray ((H*W,) names, '' for none)."""
    world = World(scenario=name, seed=seed)
    cam = Camera(world.model)
    snap = cam.snapshot(world.data, world.stamp_ns)
    cam.close()
    return world, snap, pixel_objects(world.model, world.data, snap)


def object_of_body(model: mujoco.MjModel) -> list[str]:
    """(nbody,) the scenario object each body belongs to ('' for none); a cap belongs to its bottle."""
    names = []
    for b in range(model.nbody):
        root = b
        while root and not (mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, root) or "").startswith(
                ("obj_", "cap_")):
            root = model.body_parentid[root]
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, root) or "" if root else ""
        names.append(name.replace("cap_", "obj_", 1))
    return names


def pixel_objects(model: mujoco.MjModel, data: mujoco.MjData, snap: CameraSnapshot) -> np.ndarray:
    """The object every pixel's ray hits first, by a ray cast of the camera (groups as rendered)."""
    rays = Camera(model, renderer="raycast").intr.rays()
    pos, rot = optical_pose(model, data)
    n = len(rays)
    geom, dist = np.zeros(n, np.int32), np.zeros(n)
    groups = np.array([1, 1, 1, 0, 0, 0], dtype=np.uint8)
    mujoco.mj_multiRay(model, data, pos, (rays @ rot.T).ravel(), groups, True, -1, geom, dist, None, n, 100.0)
    owner = np.array(object_of_body(model) + [""])
    return owner[np.where(geom >= 0, model.geom_bodyid[geom], -1)]


def object_geoms(model: mujoco.MjModel, name: str) -> list[int]:
    owner = object_of_body(model)
    return [g for g in range(model.ngeom) if owner[model.geom_bodyid[g]] == name
            and model.geom_group[g] < 3 and model.geom_rgba[g, 3] > 0]


def object_points(model: mujoco.MjModel, data: mujoco.MjData, name: str) -> np.ndarray:
    """(k, 3) points whose hull is the object's visible geometry (spheres sampled on their surface)."""
    azimuths = np.linspace(0, 2 * math.pi, 24, endpoint=False)
    dirs = np.array([[math.cos(a) * math.cos(e), math.sin(a) * math.cos(e), math.sin(e)]
                     for a in azimuths for e in (-1.2, -0.6, 0, 0.6, 1.2)] + [[0, 0, 1], [0, 0, -1]])
    out = []
    for g in object_geoms(model, name):
        hull, grow = geom_hull(model, data, g)
        out.append(hull if grow == 0 else (hull[:, None, :] + grow * dirs[None]).reshape(-1, 3))
    return np.vstack(out)


def truth_centre_xy(points: np.ndarray) -> np.ndarray:
    """Middle of the extent of points along their horizontal principal axes (exact min / max)."""
    xy = points[:, :2]
    mean = xy.mean(axis=0)
    _, vecs = np.linalg.eigh(np.cov((xy - mean).T))
    local = (xy - mean) @ vecs
    return mean + vecs @ ((local.min(axis=0) + local.max(axis=0)) / 2)


def gap(model: mujoco.MjModel, data: mujoco.MjData, a: str, b: str, cap_m: float = 0.1) -> float:
    """Smallest distance between the geoms of objects a and b, m (``cap_m`` when farther)."""
    best = cap_m
    for ga in object_geoms(model, a):
        for gb in object_geoms(model, b):
            best = min(best, mujoco.mj_geomDistance(model, data, ga, gb, cap_m, None))
    return max(best, 0.0)


def objects(model: mujoco.MjModel) -> list[str]:
    return sorted({n for n in object_of_body(model) if n})


def box_bounds(seed: int) -> tuple[list[float], list[float]]:
    """The pass-through box of a box scenario: its inside, inset from the walls, from below its floor up."""
    box = load_scenario("empty_box", seed).box
    x, y, z = box.pose[:3]
    ix, iy, _ = box.inner_size
    floor = z + box.wall
    return ([x - ix / 2 + BOX_INSET_M, y - iy / 2 + BOX_INSET_M, floor - 0.02],
            [x + ix / 2 - BOX_INSET_M, y + iy / 2 - BOX_INSET_M, floor + 0.3])


TABLE_BOUNDS = ([0.28, -0.3, 0.7], [0.75, 0.3, 1.0])  # table_reach and a margin, from below the top up


def run(name: str, seed: int, bounds) -> tuple[P.Segmentation, tuple, np.ndarray]:
    """Pipeline on a scene; also the truth object of every segmented point."""
    _, snap, owner = scene(name, seed)
    pts, pix = P.snapshot_cloud(snap)
    seg, clusters = P.detect(pts, pix, *bounds, seed=seed)
    return seg, clusters, owner[seg.pixels]


def composition(seg: P.Segmentation, owner: np.ndarray) -> list[set[str]]:
    """Per cluster, the objects it holds (at least HOLD_SHARE of its points)."""
    out = []
    for i in range(seg.n_clusters):
        names, counts = np.unique(owner[seg.labels == i], return_counts=True)
        total = counts.sum()
        out.append({str(n) for n, c in zip(names, counts, strict=True) if n and c >= HOLD_SHARE * total})
    return out


def visible(seg: P.Segmentation, owner: np.ndarray) -> set[str]:
    names, counts = np.unique(owner, return_counts=True)
    return {str(n) for n, c in zip(names, counts, strict=True) if n and c >= MIN_VISIBLE}


def linked(world: World, group: set[str]) -> bool:
    """Whether the objects of a group are connected by gaps under MERGE_GAP_M."""
    group = sorted(group)
    reached, todo = {group[0]}, [group[0]]
    while todo:
        a = todo.pop()
        for b in group:
            if b not in reached and gap(world.model, world.data, a, b) < MERGE_GAP_M:
                reached.add(b)
                todo.append(b)
    return len(reached) == len(group)


def components(world: World, names: list[str]) -> int:
    """Number of groups of objects linked by gaps under MERGE_GAP_M (the fewest clusters allowed)."""
    left, count = set(names), 0
    while left:
        count += 1
        todo = [left.pop()]
        while todo:
            a = todo.pop()
            near = {b for b in left if gap(world.model, world.data, a, b) < MERGE_GAP_M}
            left -= near
            todo.extend(near)
    return count


def isolated(world: World, name: str) -> bool:
    others = [o for o in objects(world.model) if o != name]
    return all(gap(world.model, world.data, name, o) >= ISOLATED_GAP_M for o in others)


# ------------------------------------------------------------------ pure functions on synthetic data


def fake_snapshot(depth: np.ndarray, pose=(0.5, 0.0, 1.5, 0.0, 1.0, 0.0, 0.0)) -> CameraSnapshot:
    """A depth-only snapshot of a camera looking straight down (optical z = base -z) from 1.5 m."""
    h, w = depth.shape
    return CameraSnapshot(stamp_ns=1, camera="cam", width=w, height=h, fx=300.0, fy=300.0, cx=(w - 1) / 2,
                          cy=(h - 1) / 2, pose=pose, rgb=b"", depth=depth.astype(np.float32).tobytes(),
                          renderer="test")


def test_back_project_then_project_is_the_pixel():
    depth = np.full((40, 60), 1.2, np.float32)
    depth[5, 7] = 0.0  # no return
    depth[6, 8] = np.nan
    snap = fake_snapshot(depth)
    pts, pix = P.snapshot_cloud(snap)
    assert len(pts) == 40 * 60 - 2 and 5 * 60 + 7 not in pix and 6 * 60 + 8 not in pix
    np.testing.assert_allclose(pts[:, 2], 1.5 - 1.2, atol=1e-6)  # looking down: z = 1.5 - depth
    uv = P.project(pts, snap)
    v, u = np.divmod(pix, 60)
    np.testing.assert_allclose(uv, np.column_stack([u, v]), atol=1e-6)
    centre = pts[pix == 20 * 60 + 30][0]
    # optical x = base x, optical y = base -y
    assert centre[:2] == pytest.approx([0.5 + 0.5 * 1.2 / 300, 0.0 - 0.5 * 1.2 / 300], abs=1e-6)


@pytest.mark.parametrize(("lo", "hi", "match"), [
    ([0, 0, 1], [1, 1, 0], r"bounds_min.z = 1.0 m is above bounds_max.z = 0.0 m"),
    ([0, float("nan"), 0], [1, 1, 1], r"bounds_min must be finite"),
    ([0, 0], [1, 1, 1], r"bounds_min must have 3 values"),
    ([0, 0, 0], [1, float("inf"), 1], r"bounds_max must be finite"),
])
def test_bad_bounds_are_named(lo, hi, match):
    with pytest.raises(P.PerceptionError, match=match):
        P.check_bounds(lo, hi)


def test_principal_axes_major_first_right_handed():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(2000, 3)) * [0.1, 0.03, 0.01]
    yaw = 0.6
    rot = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]])
    axes = P.principal_axes(pts @ rot.T)
    np.testing.assert_allclose(np.abs(axes.T @ rot), np.eye(3), atol=0.05)
    assert np.linalg.det(axes) == pytest.approx(1.0)


def test_top_approach_closes_across_the_narrow_side():
    # a 12 x 4 x 6 cm brick at yaw 30 deg, top at 0.81 m
    rng = np.random.default_rng(1)
    local = rng.uniform(-1, 1, size=(3000, 3)) * [0.06, 0.02, 0.03]
    yaw = math.radians(30)
    rot = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]])
    pts = local @ rot.T + [0.5, 0.1, 0.78]
    c = P.describe(pts)
    assert c.centroid == pytest.approx([0.5, 0.1, 0.78], abs=2e-3)
    assert c.top_z == pytest.approx(0.81, abs=1e-3) and c.n_points == 3000
    assert c.extent == pytest.approx([0.12, 0.06, 0.04], abs=4e-3)
    assert len(c.approaches) == 2
    first, second = (quat_to_rot(a[3:]) for a in c.approaches)
    assert c.approaches[0][:3] == pytest.approx([0.5, 0.1, 0.81], abs=2e-3)
    np.testing.assert_allclose(first[:, 2], [0, 0, -1], atol=1e-9)  # hand z down, into the object
    minor = rot[:, 1]
    assert abs(first[:, 0] @ minor) == pytest.approx(1.0, abs=1e-3)  # fingers close along the minor axis
    assert abs(second[:, 0] @ rot[:, 0]) == pytest.approx(1.0, abs=1e-3)  # the other: along the major
    np.testing.assert_allclose(first @ first.T, np.eye(3), atol=1e-9)


#: Synthetic touching objects: the approach lands on the taller one's top within this, m (x, y).
TOP_PART_TOL_M = 0.005


def _block(rng: np.random.Generator, centre, half, n: int = 3000) -> np.ndarray:
    """Points uniform in an axis-aligned block (centre (3,), half sizes (3,), m)."""
    return rng.uniform(-1, 1, size=(n, 3)) * half + centre


def test_touching_objects_are_approached_over_the_highest_one():
    # a 6 x 6 x 10 cm can touching a 10 x 8 x 3 cm sponge: one cluster whose footprint centre is between them
    rng = np.random.default_rng(3)
    can = _block(rng, [0.5, 0.0, 0.81], [0.03, 0.03, 0.05])
    sponge = _block(rng, [0.58, 0.0, 0.775], [0.05, 0.04, 0.015])
    pts = np.vstack([can, sponge])
    assert P.cluster_labels(pts).max() == 0  # one cluster
    c = P.describe(pts)
    assert abs(c.centroid[0] - 0.55) < TOP_PART_TOL_M  # the footprint's centre: off the can
    assert len(c.approaches) == 2
    for a in c.approaches:
        assert np.hypot(a[0] - 0.5, a[1] - 0.0) < TOP_PART_TOL_M and a[2] == pytest.approx(c.top_z)
    top = P.top_part(pts)
    assert np.all(top[:, 2] >= c.top_z - P.TOP_PART_DEPTH_M)
    assert np.all(np.abs(top[:, 0] - 0.5) <= 0.03 + 1e-9)  # the can's points only


def test_a_stacked_object_is_approached_and_an_isolated_one_keeps_its_top_centre():
    rng = np.random.default_rng(4)
    # a 6 cm cube on the end of a 20 x 6 x 2 cm board: the approach goes over the cube, not the board's middle
    a = _block(rng, [0.5, 0.0, 0.81], [0.03, 0.03, 0.03])
    b = _block(rng, [0.57, 0.0, 0.77], [0.1, 0.03, 0.01])
    c = P.describe(np.vstack([a, b]))
    assert np.hypot(c.approaches[0][0] - 0.5, c.approaches[0][1]) < TOP_PART_TOL_M
    # one block alone: its top part is centred, the approach stays at the footprint centre
    alone = P.describe(a)
    assert alone.approaches[0][:2] == pytest.approx(alone.centroid[:2], abs=1e-12)


def test_an_object_with_a_higher_end_is_approached_at_its_centre():
    # a toy hammer lying flat: a 12 x 2.5 x 2 cm handle, a 3 x 6 x 3 cm head on its end, 1 cm higher
    rng = np.random.default_rng(5)
    handle = _block(rng, [0.5, 0.0, 0.77], [0.06, 0.0125, 0.01])
    head = _block(rng, [0.575, 0.0, 0.775], [0.015, 0.03, 0.015])
    c = P.describe(np.vstack([handle, head]))
    assert c.approaches[0][:2] == pytest.approx(c.centroid[:2], abs=1e-12)  # on the handle, not the head


#: A part cut from merged objects has its footprint centre this near its object's, m (the cut falls within a
#: band of CUT_BAND_M past the objects' junction).
CUT_CENTRE_TOL_M = 0.015


def test_touching_flat_objects_are_cut_apart_where_the_cluster_is_lowest():
    # a 9 x 6 x 3 cm sponge end to end with a 12 x 3 x 2.4 cm hammer, turned 30 deg: DBSCAN sees one cluster
    # 21 cm long, longer than any one object; cut where it is lowest, each part's centre is its object's
    rng = np.random.default_rng(6)
    c, s = math.cos(math.radians(30)), math.sin(math.radians(30))
    turn = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    sponge_c, hammer_c = np.array([-0.06, 0.0, 0.775]), np.array([0.045, 0.0, 0.772])
    sponge = _block(rng, sponge_c, [0.045, 0.03, 0.015]) @ turn.T
    hammer = _block(rng, hammer_c, [0.06, 0.015, 0.012]) @ turn.T
    pts = np.vstack([sponge, hammer]) + [0.5, 0.0, 0.0]
    raw = P.cluster_labels(pts)
    assert raw.max() == 0  # one cluster
    labels = P.cut_labels(pts, raw)
    assert labels.max() == 1
    truth = [(turn @ sponge_c)[:2] + [0.5, 0.0], (turn @ hammer_c)[:2] + [0.5, 0.0]]
    centres = [P.horizontal_frame(pts[labels == i])[0] for i in range(2)]
    for t in truth:
        assert min(np.hypot(*(cc - t)) for cc in centres) < CUT_CENTRE_TOL_M, (t, centres)
    # one object, as long as the hammer, or a 10 cm ring (wider than the roll of tape), is not cut
    hammer_alone = _block(rng, [0.5, 0.0, 0.78], [0.06, 0.015, 0.012])
    a, r = rng.uniform(0, 2 * math.pi, 3000), np.sqrt(rng.uniform(0.038**2, 0.05**2, 3000))
    tape = np.column_stack([0.5 + r * np.cos(a), r * np.sin(a), rng.uniform(0.75, 0.8, 3000)])
    for one in (hammer_alone, tape):
        assert P.cut_labels(one, P.cluster_labels(one)).max() == 0


def test_four_touching_flat_objects_in_a_row_are_cut_into_four():
    # four 9 x 6 x 2.5 cm blocks end to end along x, grooved 1.5 cm deep where they meet: one DBSCAN cluster
    # 36 cm long, cut three times (MAX_CUTS allows the box's five objects), each part's centre its block's
    rng = np.random.default_rng(7)
    centres = [np.array([0.36 + 0.09 * i, 0.0, 0.7725]) for i in range(4)]
    pts = np.vstack([_block(rng, c, [0.045, 0.03, 0.0125]) for c in centres])
    d = (pts[:, 0] - 0.405) % 0.09
    pts = pts[(np.minimum(d, 0.09 - d) > 0.004) | (pts[:, 2] < 0.77)]  # the grooves where they meet
    raw = P.cluster_labels(pts)
    assert raw.max() == 0
    labels = P.cut_labels(pts, raw)
    assert labels.max() == 3
    parts = [P.horizontal_frame(pts[labels == i])[0] for i in range(4)]
    for c in centres:
        assert min(np.hypot(*(p - c[:2])) for p in parts) < CUT_CENTRE_TOL_M, (c, parts)


def test_plane_removed_and_two_blobs_clustered():
    rng = np.random.default_rng(2)
    n = 20000
    table = np.column_stack([rng.uniform(0.3, 0.7, n), rng.uniform(-0.2, 0.2, n), np.full(n, 0.75)])
    blob = lambda c: rng.uniform(-1, 1, size=(1500, 3)) * 0.02 + c  # noqa: E731
    pts = np.vstack([table, blob([0.4, 0.0, 0.78]), blob([0.6, 0.1, 0.78])])
    seg = P.segment(pts, np.arange(len(pts)), [0.3, -0.2, 0.7], [0.7, 0.2, 1.0], seed=3)
    assert seg.plane == pytest.approx([0, 0, 1, -0.75], abs=1e-3)
    assert seg.n_clusters == 2 and seg.n_inside == len(pts)
    centres = sorted(tuple(np.round(seg.cluster(i).mean(axis=0)[:2], 2)) for i in range(2))
    assert centres == [(0.4, 0.0), (0.6, 0.1)]


def test_nothing_inside_the_bounds_is_named():
    pts = np.zeros((10, 3))
    with pytest.raises(P.PerceptionError, match="no depth points inside bounds_min"):
        P.segment(pts, np.arange(10), [1, 1, 1], [2, 2, 2])


def test_cap_errors_name_the_field():
    pts = np.zeros((100, 3))
    with pytest.raises(P.PerceptionError, match="near must be 3 finite values"):
        P.find_cap(pts, [0, float("nan"), 0], 0.1)
    with pytest.raises(P.PerceptionError, match="radius_m must be a positive"):
        P.find_cap(pts, [0, 0, 0], -1.0)
    with pytest.raises(P.PerceptionError, match="0 points within radius_m"):
        P.find_cap(pts, [5, 5, 5], 0.1)


# ------------------------------------------------------------------ rendered scenes vs. the truth


def check_isolated_centroids(name: str, seed: int, bounds) -> list[str]:
    """Assert every isolated object's cluster centre is within CENTROID_TOL_M of the truth; the names."""
    world, _, _ = scene(name, seed)
    seg, clusters, owner = run(name, seed, bounds)
    judged = []
    holds_all = composition(seg, owner)
    for cluster, holds in zip(clusters, holds_all, strict=True):
        if len(holds) != 1 or not isolated(world, (obj := next(iter(holds)))):
            continue
        assert sum(obj in h for h in holds_all) == 1, f"{name} seed {seed}: isolated {obj} split"
        pts = object_points(world.model, world.data, obj)
        err = np.hypot(*(np.array(cluster.centroid[:2]) - truth_centre_xy(pts)))
        assert err < CENTROID_TOL_M, f"{name} seed {seed}: {obj} centre {err * 1e3:.1f} mm off"
        assert abs(cluster.top_z - pts[:, 2].max()) < TOP_TOL_M, f"{name} seed {seed}: {obj} top"
        judged.append(obj)
    return judged


@pytest.mark.parametrize("seed", TABLE_SEEDS)
def test_clear_table_centroids_within_1cm(seed):
    world, _, _ = scene("clear_table", seed)
    judged = check_isolated_centroids("clear_table", seed, TABLE_BOUNDS)
    everyone = [o for o in objects(world.model) if isolated(world, o)]
    assert sorted(judged) == sorted(everyone) == objects(world.model), (judged, everyone)


@pytest.mark.parametrize("seed", BOX_SEEDS)
def test_empty_box_clusters(seed):
    """The 5 objects of empty_box: every cluster is objects, no object is lost, merges only of neighbours.

    Judged: a cluster holding several objects is fine when they are linked by gaps under MERGE_GAP_M
    (2 cm); an object seen in two clusters is fine only when a neighbour (gap under 2 cm) shares one of
    them (it hides part of the object, as a duck lying on a hammer's handle).  So the count lies between
    the number of 2-cm-linked groups and 5 plus such occlusion splits.
    """
    world, _, _ = scene("empty_box", seed)
    seg, clusters, owner = run("empty_box", seed, box_bounds(seed))
    holds = composition(seg, owner)
    names = objects(world.model)
    assert all(holds), f"seed {seed}: a cluster of no object: {holds}"
    for group in holds:
        assert len(group) == 1 or linked(world, group), f"seed {seed}: {group} merged but apart"
    seen = visible(seg, owner)
    assert seen == set(names), f"seed {seed}: objects not seen: {set(names) - seen}"
    splits = 0
    for obj in names:
        homes = [g for g in holds if obj in g]
        assert homes, f"seed {seed}: {obj} is in no cluster"
        if len(homes) > 1:
            neighbours = {o for g in homes for o in g} - {obj}
            assert any(gap(world.model, world.data, obj, o) < MERGE_GAP_M for o in neighbours), \
                f"seed {seed}: {obj} split over {homes} with no neighbour hiding it"
            splits += len(homes) - 1
    assert components(world, names) <= len(clusters) <= len(names) + splits
    check_isolated_centroids("empty_box", seed, box_bounds(seed))


def cap_hull(world: World) -> np.ndarray:
    """(k, 3) m: the hull points of the visible cap's geoms."""
    m, d = world.model, world.data
    body = next(b for b in range(m.nbody) if (mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b) or "")
                .startswith("cap_"))
    return np.vstack([geom_hull(m, d, g)[0] for g in range(m.ngeom)
                      if m.geom_bodyid[g] == body and m.geom_rgba[g, 3] > 0])


def cap_truth(world: World) -> np.ndarray:
    """Centre of the visible cap's geometry (footprint centre, middle of its height), m."""
    hull = cap_hull(world)
    return np.r_[truth_centre_xy(hull), (hull[:, 2].min() + hull[:, 2].max()) / 2]


#: the cap's measured diameter against its geometry's (the camera sees its top and one side), m
CAP_DIAMETER_TOL_M = 0.002


@pytest.mark.parametrize("bottle", range(1, 9))
def test_held_bottle_cap_within_1cm(bottle):
    world, snap, _ = scene(f"held_bottle_{bottle}", 0)
    truth = cap_truth(world)
    pts, _ = P.snapshot_cloud(snap)
    found = P.find_cap(pts, truth + [0.0, 0.0, 0.04], 0.12)  # near: 4 cm above the cap
    centre, approach, cap = found.centre, found.approach, found.points
    assert np.hypot(*(centre[:2] - truth[:2])) < CAP_TOL_M
    assert abs(centre[2] - truth[2]) < CAP_TOL_M
    assert approach[:2] == pytest.approx(centre[:2].tolist()) and approach[2] >= centre[2]
    np.testing.assert_allclose(quat_to_rot(approach[3:])[:, 2], [0, 0, -1], atol=1e-9)
    assert len(cap) >= P.MIN_CAP_POINTS
    m = world.model
    top = m.geom(next(g for g in range(m.ngeom) if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CYLINDER
                      and (m.body(m.geom_bodyid[g]).name or "").startswith("cap_")))
    diameter = 2 * float(top.size[0])  # the cap's top disc; the skirt's boxes end at its rim
    assert abs(found.diameter_m - diameter) < CAP_DIAMETER_TOL_M, (found.diameter_m, diameter)


def test_detect_is_deterministic_for_a_seed():
    a = run("empty_box", 3, box_bounds(3))[1]
    b = run("empty_box", 3, box_bounds(3))[1]
    assert a == b
