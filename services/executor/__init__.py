"""Primitive executors: one process per embodiment, running manipulation primitives."""
