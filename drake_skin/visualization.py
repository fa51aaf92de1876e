"""Meshcat, always on localhost."""

from __future__ import annotations

from pydrake.geometry import Meshcat, MeshcatParams


def start_meshcat(port: int | None = None) -> Meshcat:
    """A Meshcat server bound to 127.0.0.1 (its default host is all interfaces)."""
    params = MeshcatParams()
    params.host = "localhost"
    if port is not None:
        params.port = port
    return Meshcat(params)
