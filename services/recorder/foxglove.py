"""Foxglove well-known schemas for camera frames, so Foxglove / Lichtblick show them.

A :class:`~common.messages.CameraSnapshot` on key ``K`` is also written as

* ``K/rgb``: ``foxglove.RawImage``, encoding ``rgb8``;
* ``K/depth``: ``foxglove.RawImage``, encoding ``32FC1`` (little-endian float32 metres);
* ``K/calibration``: ``foxglove.CameraCalibration`` (pinhole, no distortion).

An :class:`~common.messages.AnnotatedImage` (what perception saw) on key ``K`` is also written as
``K/image``: ``foxglove.CompressedImage`` (JPEG or PNG) or ``foxglove.RawImage`` (``rgb8``).

The JSON Schemas below follow Foxglove's schema documentation (field names exactly as
Foxglove's; ``bytes`` fields are base64 strings marked ``contentEncoding: base64``, the way
Foxglove's JSON message encoding carries bytes).  These topics are MCAP channel names
derived from a Zenoh key, not Zenoh keys: nothing is published under them.
"""

from __future__ import annotations

import base64
import json
import sys
from dataclasses import dataclass

RAW_IMAGE = "foxglove.RawImage"
COMPRESSED_IMAGE = "foxglove.CompressedImage"
CAMERA_CALIBRATION = "foxglove.CameraCalibration"

RGB_SUFFIX = "rgb"
DEPTH_SUFFIX = "depth"
CALIBRATION_SUFFIX = "calibration"
IMAGE_SUFFIX = "image"

RGB_BYTES_PER_PIXEL = 3
DEPTH_BYTES_PER_PIXEL = 4  # float32

_TIME = {
    "type": "object",
    "title": "time",
    "description": "Timestamp: seconds and nanoseconds",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
    },
    "required": ["sec", "nsec"],
}

_FRAME_ID = {
    "type": "string",
    "description": "Frame of reference: origin at the optical centre, +x right, +y down, +z forward",
}


def _uint32(description: str) -> dict:
    return {"type": "integer", "minimum": 0, "maximum": 2**32 - 1, "description": description}


def _float64_array(description: str, length: int | None = None) -> dict:
    schema: dict = {"type": "array", "items": {"type": "number"}, "description": description}
    if length is not None:
        schema["minItems"] = schema["maxItems"] = length
    return schema


RAW_IMAGE_SCHEMA: dict = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": RAW_IMAGE,
    "description": "A raw image",
    "type": "object",
    "properties": {
        "timestamp": {**_TIME, "description": "Timestamp of image"},
        "frame_id": _FRAME_ID,
        "width": _uint32("Image width in pixels"),
        "height": _uint32("Image height in pixels"),
        "encoding": {"type": "string", "description": "Encoding of the raw image data, e.g. rgb8, 32FC1"},
        "step": _uint32("Byte length of a single row"),
        "data": {"type": "string", "contentEncoding": "base64", "description": "Raw image data"},
    },
    "required": ["timestamp", "frame_id", "width", "height", "encoding", "step", "data"],
}

CAMERA_CALIBRATION_SCHEMA: dict = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": CAMERA_CALIBRATION,
    "description": "Camera calibration parameters",
    "type": "object",
    "properties": {
        "timestamp": {**_TIME, "description": "Timestamp of calibration data"},
        "frame_id": _FRAME_ID,
        "width": _uint32("Image width"),
        "height": _uint32("Image height"),
        "distortion_model": {"type": "string", "description": "Name of distortion model, e.g. plumb_bob"},
        "D": _float64_array("Distortion parameters"),
        "K": _float64_array("Intrinsic camera matrix (3x3 row-major matrix)", 9),
        "R": _float64_array("Rectification matrix (stereo cameras only, 3x3 row-major matrix)", 9),
        "P": _float64_array("Projection/camera matrix (3x4 row-major matrix)", 12),
    },
    "required": ["timestamp", "frame_id", "width", "height", "distortion_model", "D", "K", "R", "P"],
}

COMPRESSED_IMAGE_SCHEMA: dict = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": COMPRESSED_IMAGE,
    "description": "A compressed image",
    "type": "object",
    "properties": {
        "timestamp": {**_TIME, "description": "Timestamp of image"},
        "frame_id": _FRAME_ID,
        "data": {"type": "string", "contentEncoding": "base64", "description": "Compressed image data"},
        "format": {"type": "string", "description": "Image format: jpeg, png, webp or avif"},
    },
    "required": ["timestamp", "frame_id", "data", "format"],
}

SCHEMAS: dict[str, dict] = {RAW_IMAGE: RAW_IMAGE_SCHEMA, CAMERA_CALIBRATION: CAMERA_CALIBRATION_SCHEMA,
                            COMPRESSED_IMAGE: COMPRESSED_IMAGE_SCHEMA}


@dataclass(frozen=True)
class Derived:
    """One Foxglove message derived from a camera frame.

    Attributes:
        topic: MCAP topic, ``<key>/<suffix>``.
        schema_name: ``foxglove.RawImage`` or ``foxglove.CameraCalibration``.
        data: UTF-8 JSON of the message.
    """
    topic: str
    schema_name: str
    data: bytes


def derived_topic(key: str, suffix: str) -> str:
    """MCAP topic of a derived channel (a channel name, never published on Zenoh)."""
    return f"{key}/{suffix}"


def timestamp(stamp_ns: int) -> dict:
    """Foxglove ``time`` from integer nanoseconds."""
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def _image(snap, encoding: str, bytes_per_pixel: int, data: bytes) -> dict:
    return {
        "timestamp": timestamp(snap.stamp_ns),
        "frame_id": snap.camera,
        "width": snap.width,
        "height": snap.height,
        "encoding": encoding,
        "step": snap.width * bytes_per_pixel,
        "data": base64.b64encode(data).decode("ascii"),
    }


def calibration(snap) -> dict:
    """Pinhole calibration (``plumb_bob`` with zero distortion) of a snapshot's intrinsics."""
    fx, fy, cx, cy = snap.fx, snap.fy, snap.cx, snap.cy
    return {
        "timestamp": timestamp(snap.stamp_ns),
        "frame_id": snap.camera,
        "width": snap.width,
        "height": snap.height,
        "distortion_model": "plumb_bob",
        "D": [0.0, 0.0, 0.0, 0.0, 0.0],
        "K": [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
        "R": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        "P": [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
    }


def _as_little_endian_float32(depth: bytes) -> bytes:
    """``32FC1`` is little-endian; the snapshot's float32 bytes are the sender's native order."""
    if sys.byteorder == "little":
        return depth
    import numpy as np  # only on big-endian hosts

    return np.frombuffer(depth, dtype=np.float32).astype("<f4").tobytes()


def from_snapshot(key: str, snap) -> tuple[list[Derived], list[str]]:
    """The Foxglove messages of one camera frame.

    Args:
        key: the Zenoh key the snapshot came on.
        snap: a decoded :class:`~common.messages.CameraSnapshot`; ``rgb`` is
            (height, width, 3) uint8, ``depth`` (height, width) float32, either may be empty.

    Returns:
        (messages, problems): the derived messages, and one sentence per image skipped
        because its byte count does not match width x height (empty images are skipped
        silently: the request asked for no such image).
    """
    out: list[Derived] = []
    problems: list[str] = []
    if snap.width <= 0 or snap.height <= 0:
        return out, [f"{key}: image size {snap.width}x{snap.height} is not positive"]
    pixels = snap.width * snap.height
    for suffix, enc, bpp, data in ((RGB_SUFFIX, "rgb8", RGB_BYTES_PER_PIXEL, snap.rgb),
                                   (DEPTH_SUFFIX, "32FC1", DEPTH_BYTES_PER_PIXEL, snap.depth)):
        if not data:
            continue
        if len(data) != pixels * bpp:
            problems.append(f"{key}: {suffix} has {len(data)} bytes, expected"
                            f" {snap.width}x{snap.height}x{bpp} = {pixels * bpp}")
            continue
        if suffix == DEPTH_SUFFIX:
            data = _as_little_endian_float32(data)
        msg = _image(snap, enc, bpp, data)
        out.append(Derived(derived_topic(key, suffix), RAW_IMAGE, _dumps(msg)))
    out.append(Derived(derived_topic(key, CALIBRATION_SUFFIX), CAMERA_CALIBRATION, _dumps(calibration(snap))))
    return out, problems


def from_annotated(key: str, img) -> tuple[list[Derived], list[str]]:
    """The Foxglove image of one :class:`~common.messages.AnnotatedImage`; (messages, problems) as
    :func:`from_snapshot`."""
    topic = derived_topic(key, IMAGE_SUFFIX)
    if img.encoding in ("jpeg", "png"):
        msg = {"timestamp": timestamp(img.stamp_ns), "frame_id": img.camera, "format": img.encoding,
               "data": base64.b64encode(img.data).decode("ascii")}
        return [Derived(topic, COMPRESSED_IMAGE, _dumps(msg))], []
    if img.encoding == "rgb8":
        need = img.width * img.height * RGB_BYTES_PER_PIXEL
        if img.width <= 0 or img.height <= 0 or len(img.data) != need:
            return [], [f"{key}: rgb8 image of {len(img.data)} bytes, expected {img.width}x{img.height}x3"]
        return [Derived(topic, RAW_IMAGE, _dumps(_image(img, "rgb8", RGB_BYTES_PER_PIXEL, img.data)))], []
    return [], [f"{key}: image encoding {img.encoding!r} is not jpeg, png or rgb8"]


def _dumps(obj: dict) -> bytes:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()
