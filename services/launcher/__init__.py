"""The local launcher: ``mp up`` / ``mp down`` / ``mp ps`` over ``deploy/compose.yaml``."""
