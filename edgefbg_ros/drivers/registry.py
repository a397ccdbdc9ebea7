"""Backends by name (the driver's ``backend`` parameter)."""

from __future__ import annotations

from edgefbg_ros.drivers.base import Backend
from edgefbg_ros.drivers.replay import ReplayBackend
from edgefbg_ros.drivers.seabreeze import SeabreezeBackend
from edgefbg_ros.drivers.sim import SimBackend

BACKENDS = ('sim', 'replay', 'seabreeze')


def make_backend(name: str, **options) -> Backend:
    """Construct the backend ``name`` with its keyword options."""
    if name == 'sim':
        return SimBackend(**options)
    if name == 'replay':
        return ReplayBackend(**options)
    if name == 'seabreeze':
        return SeabreezeBackend(**options)
    raise ValueError(f"unknown driver backend '{name}'; choose one of {BACKENDS}")
