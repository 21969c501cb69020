"""``python -m services.perception`` over real Zenoh: a router in the test, sim and perception as processes.

The module's sim + perception start in about 2 s and its tests take about 10 s in all, so none is marked slow.
"""

from __future__ import annotations

import json
import queue
import time

import cv2
import numpy as np
import pytest

from common import codec, keys
from common.messages import AnnotatedImage, CapReply, CapRequest, DetectReply, DetectRequest
from common.scenario import load_scenario
from common.service import Bus
from tests.zenoh_helpers import Service, peer, router, wait_alive

CELL = "perc"
START_TIMEOUT_S = 60.0  # the torso's sim builds its model first; two cores, other suites may run
QUERY_TIMEOUT_S = 30.0
SEED = 2


@pytest.fixture(scope="module")
def bus_endpoint():
    with router() as endpoint:
        yield endpoint


@pytest.fixture(scope="module")
def client(bus_endpoint):
    with peer(bus_endpoint) as s:
        yield s


@pytest.fixture(scope="module")
def cell(bus_endpoint, client, tmp_path_factory):
    """The sim on empty_box and perception, alive; both stopped by SIGINT at the end (exit 0)."""
    logs = tmp_path_factory.mktemp("perception")
    sim = Service("services.sim", ["--scenario", "empty_box", "--seed", str(SEED)], bus_endpoint, CELL, logs)
    perception = Service("services.perception", [], bus_endpoint, CELL, logs)
    try:
        assert wait_alive(client, keys.alive(CELL, "sim"), START_TIMEOUT_S), sim.log()
        assert wait_alive(client, keys.alive(CELL, "perception"), START_TIMEOUT_S), perception.log()
        yield perception
    finally:
        rc_perception = perception.stop()
        sim.stop()
    assert rc_perception == 0, perception.log()


def box_bounds() -> tuple[list[float], list[float]]:
    box = load_scenario("empty_box", SEED).box
    x, y, z = box.pose[:3]
    ix, iy, _ = box.inner_size
    floor = z + box.wall
    inset = 0.015
    return ([x - ix / 2 + inset, y - iy / 2 + inset, floor - 0.02],
            [x + ix / 2 - inset, y + iy / 2 - inset, floor + 0.3])


def raw_query(session, key: str, payload: bytes | None, cls):
    """One query with a raw payload; the first reply decoded as ``cls``."""
    for reply in session.get(key, payload=payload, timeout=QUERY_TIMEOUT_S):
        assert reply.ok is not None, reply.err.payload.to_string()
        return codec.decode(reply.ok.payload, cls)
    raise TimeoutError(key)


def test_detect_finds_the_box_objects_and_publishes_an_image(cell, client):
    images: queue.Queue = queue.Queue()
    sub = Bus(client).subscribe(keys.perception_annotated(CELL), AnnotatedImage, lambda m, _k: images.put(m))
    lo, hi = box_bounds()
    t0 = time.monotonic()
    out = Bus(client).query(keys.perception_detect(CELL), DetectRequest(bounds_min=lo, bounds_max=hi, seed=1),
                            DetectReply, QUERY_TIMEOUT_S)
    elapsed = time.monotonic() - t0
    assert out.error == "", out.error
    assert 3 <= len(out.clusters) <= 7, [c.centroid for c in out.clusters]
    assert out.stamp_ns > 0 and out.n_points > 1000
    assert out.plane[2] == pytest.approx(1.0, abs=0.01)
    assert -out.plane[3] == pytest.approx(lo[2] + 0.02, abs=3e-3)  # the box floor
    for c in out.clusters:
        assert lo[0] <= c.centroid[0] <= hi[0] and lo[1] <= c.centroid[1] <= hi[1]
        assert len(c.approaches) == 2 and c.approaches[0][2] == pytest.approx(c.top_z)
    image = images.get(timeout=10.0)
    sub.undeclare()
    assert image.encoding == "jpeg" and image.stamp_ns == out.stamp_ns
    assert f"{len(out.clusters)} cluster" in image.caption
    picture = cv2.imdecode(np.frombuffer(image.data, np.uint8), cv2.IMREAD_COLOR)
    assert picture.shape == (image.height, image.width, 3)
    print(f"detect over Zenoh: {len(out.clusters)} clusters in {elapsed * 1e3:.0f} ms")


def test_bad_requests_are_answered_with_errors_and_it_serves_on(cell, client):
    key = keys.perception_detect(CELL)
    bad = raw_query(client, key, b"{not json", DetectReply)
    assert "malformed DetectRequest" in bad.error and bad.clusters == ()
    nan = json.dumps({"bounds_min": [0.3, float("nan"), 0.7], "bounds_max": [0.7, 0.2, 1.0]}).encode()
    assert "bounds_min" in raw_query(client, key, nan, DetectReply).error
    assert "malformed DetectRequest" in raw_query(client, key, None, DetectReply).error
    lo, hi = box_bounds()
    bus = Bus(client)
    flipped = bus.query(key, DetectRequest(bounds_min=hi, bounds_max=lo), DetectReply, QUERY_TIMEOUT_S)
    assert "is above bounds_max" in flipped.error and "bounds_min.x" in flipped.error
    empty = Bus(client).query(key, DetectRequest(bounds_min=[5, 5, 5], bounds_max=[6, 6, 6]), DetectReply,
                              QUERY_TIMEOUT_S)
    assert "no depth points inside bounds_min" in empty.error and empty.stamp_ns > 0
    camera = bus.query(key, DetectRequest(bounds_min=lo, bounds_max=hi, camera="no/such"), DetectReply,
                       QUERY_TIMEOUT_S)
    assert "camera must be a name" in camera.error
    cap = raw_query(client, keys.perception_cap(CELL), b"[]", CapReply)
    assert "malformed CapRequest" in cap.error and not cap.found
    far = bus.query(keys.perception_cap(CELL), CapRequest(near=[3.0, 3.0, 3.0], radius_m=0.05), CapReply,
                    QUERY_TIMEOUT_S)
    assert not far.found and "points within radius_m" in far.error
    good = Bus(client).query(key, DetectRequest(bounds_min=lo, bounds_max=hi), DetectReply, QUERY_TIMEOUT_S)
    assert good.error == "" and good.clusters
    assert cell.proc.poll() is None, cell.log()


def test_cap_query_over_zenoh(cell, client):
    lo, hi = box_bounds()
    objs = Bus(client).query(keys.perception_detect(CELL), DetectRequest(bounds_min=lo, bounds_max=hi),
                             DetectReply, QUERY_TIMEOUT_S)
    top = max(objs.clusters, key=lambda c: c.top_z)
    near = [top.centroid[0], top.centroid[1], top.top_z + 0.03]
    cap = Bus(client).query(keys.perception_cap(CELL), CapRequest(near=near, radius_m=0.06), CapReply,
                            QUERY_TIMEOUT_S)
    assert cap.found and cap.error == ""
    assert np.hypot(cap.centre[0] - near[0], cap.centre[1] - near[1]) < 0.06
    assert cap.approach[2] == pytest.approx(top.top_z, abs=0.01)


def test_no_camera_is_an_error_and_sigint_stops_it(router_endpoint, session, tmp_path):
    """Without a sim the camera does not answer: the reply says so; SIGINT then ends the service with 0."""
    svc = Service("services.perception", ["--camera-timeout", "0.5"], router_endpoint, "nocam", tmp_path)
    try:
        assert wait_alive(session, keys.alive("nocam", "perception"), START_TIMEOUT_S), svc.log()
        out = Bus(session).query(keys.perception_detect("nocam"),
                                 DetectRequest(bounds_min=[0, 0, 0], bounds_max=[1, 1, 1]), DetectReply, 20.0)
        assert "no snapshot from camera 'head_rgbd'" in out.error and out.stamp_ns == 0
        cap = Bus(session).query(keys.perception_cap("nocam"), CapRequest(near=[0.5, 0, 1]), CapReply, 20.0)
        assert "no snapshot" in cap.error and not cap.found
    finally:
        rc = svc.stop()
    assert rc == 0, svc.log()
