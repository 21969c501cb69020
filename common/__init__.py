"""Shared code of every service: keys, messages, codec, config, clock, liveliness."""
