"""The recorder: every sample of a cell's key space into one MCAP file per run.

Modules:
    * :mod:`services.recorder.writer` -- the MCAP writer thread (queue in, zstd chunks out).
    * :mod:`services.recorder.foxglove` -- Foxglove well-known image schemas for camera frames.
    * :mod:`services.recorder.reading` -- a reader that survives files cut short by ``kill -9``.
    * :mod:`services.recorder.trace_cli` -- ``mp trace info|cat|plot``.

Recorded files need none of this project's code to be read: every channel is JSON with
a JSON Schema (or raw bytes with no schema), readable by ``mcap`` + ``json`` alone.
"""

NAME = "recorder"
