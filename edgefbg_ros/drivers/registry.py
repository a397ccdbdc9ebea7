"""Backends by name (the driver's ``backend`` parameter)."""

from __future__ import annotations

from edgefbg_ros.drivers.base import Backend

BACKENDS = ('sim', 'replay', 'seabreeze')


def make_backend(name: str, **options) -> Backend:
    """Construct the backend ``name`` with its keyword options (imports it lazily)."""
    if name == 'sim':
        from edgefbg_ros.drivers.sim import SimBackend
        return SimBackend(**options)
    if name == 'replay':
        from edgefbg_ros.drivers.replay import ReplayBackend
        return ReplayBackend(**options)
    if name == 'seabreeze':
        from edgefbg_ros.drivers.seabreeze import SeabreezeBackend
        return SeabreezeBackend(**options)
    raise ValueError(f"unknown driver backend '{name}'; choose one of {BACKENDS}")
