import os

import pytest

from tests.zenoh_helpers import Service, peer, router

os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.fixture
def router_endpoint():
    """Endpoint of a real Zenoh router on a free loopback port."""
    with router() as endpoint:
        yield endpoint


@pytest.fixture
def session(router_endpoint):
    """A peer session connected to the test's router (multicast scouting off)."""
    with peer(router_endpoint) as s:
        yield s


@pytest.fixture
def spawn(router_endpoint, tmp_path):
    """Start services as subprocesses: ``spawn("services.sim", ["--clock", "lockstep"], cell="t1")``."""
    started: list[Service] = []

    def start(module: str, args: list[str] | None = None, cell: str = "test", env=None) -> Service:
        svc = Service(module, list(args or []), router_endpoint, cell, tmp_path, env)
        started.append(svc)
        return svc

    yield start
    for svc in reversed(started):
        svc.stop()
