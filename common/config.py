"""Zenoh configuration and the flags every service shares.

Every service takes ``--cell``, ``--mode``, ``--connect``, ``--listen`` (also from
the environment: ``MP_CELL``, ``MP_MODE``, ``MP_CONNECT``, ``MP_LISTEN``).  By
default a service is a peer that connects to the router at ``tcp/127.0.0.1:7447``
with multicast scouting off, and finds its other peers through the router's gossip.
"""

from __future__ import annotations

import argparse
import json
import os

import zenoh

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"
DEFAULT_CELL = "cell0"


def zenoh_config(mode: str = "peer", connect: list[str] | None = None, listen: list[str] | None = None,
                 multicast: bool = False) -> zenoh.Config:
    """Build a Zenoh config.

    Args:
        mode: ``peer``, ``client`` or ``router``.
        connect: endpoints to connect to, e.g. ``["tcp/127.0.0.1:7447"]``.
        listen: endpoints to listen on; peers listen on an ephemeral loopback
            port by default, so that peers found by gossip can reach each other.
        multicast: enable UDP multicast scouting (off: tests and CI stay isolated).
    """
    if mode not in ("peer", "client", "router"):
        raise ValueError(f"zenoh mode {mode!r} is not one of peer, client, router")
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(multicast)))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if listen is None and mode == "peer":
        listen = ["tcp/127.0.0.1:0"]
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    return conf


def _split(value: str | None) -> list[str]:
    return [v for v in (value or "").split(",") if v]


def add_common_args(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the shared flags (cell and Zenoh) to a service's or the CLI's parser."""
    g = parser.add_argument_group("bus")
    g.add_argument("--cell", default=os.environ.get("MP_CELL", DEFAULT_CELL),
                   help="cell id, the key-space prefix mp/<cell> (env MP_CELL)")
    g.add_argument("--mode", default=os.environ.get("MP_MODE", "peer"), choices=["peer", "client", "router"],
                   help="zenoh session mode (env MP_MODE)")
    g.add_argument("--connect", default=os.environ.get("MP_CONNECT", DEFAULT_ROUTER),
                   help="comma-separated endpoints to connect to (env MP_CONNECT)")
    g.add_argument("--listen", default=os.environ.get("MP_LISTEN", ""),
                   help="comma-separated endpoints to listen on (env MP_LISTEN)")
    g.add_argument("--log-level", default=os.environ.get("MP_LOG", "INFO"))
    return parser


def config_from_args(args: argparse.Namespace) -> zenoh.Config:
    return zenoh_config(args.mode, _split(args.connect), _split(args.listen) or None)
