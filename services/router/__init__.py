"""The cell's Zenoh router (``python -m services.router``)."""
